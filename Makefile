# Two commands do all the set-up on a fresh machine (as root, Debian/Ubuntu):
#   make demo   - a short indoor sequence and its contact sheet (no model weights needed)
#   make test   - the test suite
# Both create .venv and install what is missing, system packages included.

PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
# libusb-1.0-0: open3d; libgomp1: OpenMP; g++: the rasterizer extension; X/GL client libraries: bpy.
APT_PACKAGES := libusb-1.0-0 libgomp1 g++ libx11-6 libxrender1 libxxf86vm1 libxfixes3 libxi6 libxkbcommon0 libsm6 libgl1 libegl1
STAMP  := $(VENV)/.installed

.PHONY: demo test system-deps venv clean

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	@command -v $(PYTHON) >/dev/null || { \
	  echo "$(PYTHON) not found: installing Debian's python3.11"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq python3.11 python3.11-venv python3.11-dev >/dev/null; }
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (bpy 5.0.1 needs Python 3.11)"; exit 2; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# the CPU build of torch first (a plain 'torch' would pull a multi-GB CUDA build)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[test]"
	# the compiled CPU rasterizer (C++/OpenMP torch extension), built once here
	$(PY) -m slam_core.raster.build
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/blendslam demo --out demo_out

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) demo_out .pytest_cache
