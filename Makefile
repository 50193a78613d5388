# Two commands do all the set-up on a fresh machine (as root, Debian/Ubuntu):
#   make demo   - a short indoor sequence and its contact sheet (no model weights needed)
#   make test   - the test suite
# Both create .venv and install what is missing, system packages included.
#   make test-fresh - both commands again in a bare Debian 12 root (debootstrap): the install steps
#                     themselves under test (.ci/fresh-machine, which CI runs)

PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
# libusb-1.0-0: open3d; libgomp1: OpenMP; g++: the rasterizer extension; libfreeimage3: imageio's EXR reader
# in the tests; X/GL client libraries: bpy.
APT_PACKAGES := libusb-1.0-0 libgomp1 g++ libfreeimage3 libx11-6 libxrender1 libxxf86vm1 libxfixes3 libxi6 libxkbcommon0 libsm6 libgl1 libegl1
STAMP  := $(VENV)/.installed
# the compiled CPU rasterizer: built once at install time, imported later without any build tool
EXT_SRC  := $(wildcard slam_core/raster/csrc/*.cpp)
EXT_INFO := slam_core/raster/_build/build_info.json
APT_INSTALL = if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq

.PHONY: demo test test-fresh test-blender system-deps venv clean

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing system packages:$$missing"; $(APT_INSTALL) $$missing >/dev/null; fi
	@command -v $(PYTHON) >/dev/null || { \
	  echo "$(PYTHON) not found: installing Debian's python3.11"; $(APT_INSTALL) python3.11 python3.11-venv python3.11-dev >/dev/null; }
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (bpy 5.0.1 needs Python 3.11)"; exit 2; }
	@# Debian splits venv (ensurepip) and the C headers (Python.h, for the rasterizer) off python3.11
	@$(PYTHON) -c 'import ensurepip' 2>/dev/null || { \
	  echo "installing python3.11-venv ($(PYTHON) has no ensurepip)"; $(APT_INSTALL) python3.11-venv >/dev/null; }
	@$(PYTHON) -c 'import os, sys, sysconfig; sys.exit(not os.path.isfile(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' || { \
	  echo "installing python3.11-dev (no Python.h for $(PYTHON))"; $(APT_INSTALL) python3.11-dev >/dev/null; }

$(STAMP): pyproject.toml Makefile
	@$(MAKE) --no-print-directory system-deps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# the CPU build of torch first (a plain 'torch' would pull a multi-GB CUDA build)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[synth,query,ray,test]"
	# LPIPS's linear heads (the package's wheel); --no-deps: its torchvision dependency from PyPI is a CUDA build
	# that does not load beside the CPU torch (slam_core/metrics/lpips.py builds the same network without it)
	$(PIP) install -q --no-deps lpips==0.1.4
	@touch $(STAMP)

$(EXT_INFO): $(STAMP) $(EXT_SRC)
	$(PY) -m slam_core.raster.build

venv: $(EXT_INFO)

demo: $(EXT_INFO)
	$(VENV)/bin/blendslam demo --out demo_out

test: $(EXT_INFO)
	$(PY) -m pytest -q

test-fresh:
	bash .ci/fresh-machine

# the add-on in a real Blender 4.3.2 (a Debian 13 root): install, blender -b regression, import, Run SLAM, screenshot
test-blender: $(EXT_INFO)
	bash .ci/real-blender

clean:
	rm -rf $(VENV) demo_out .pytest_cache slam_core/raster/_build
