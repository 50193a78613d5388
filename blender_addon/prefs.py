"""Preferences: the Python interpreter that has blendslam installed, and a default output folder.

The interpreter is found automatically, in this order, when the preference is left empty:
the one that built the zip (``blendslam_build.json``, written by ``blendslam addon build``), the
``BLENDSLAM_PYTHON`` environment variable, the interpreter of a ``blendslam`` command on the PATH,
and ``.venv/bin/python`` of the checkout the add-on was loaded from.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import bpy

HERE = Path(__file__).resolve().parent
_checked: dict[str, str | None] = {}  # interpreter -> None (works) or its error, checked once a session


class PythonError(Exception):
    """The interpreter is missing or cannot import blendslam (one line for the operator's report)."""


def _from_entry_point() -> str | None:
    exe = shutil.which("blendslam")
    if not exe:
        return None
    try:
        first = Path(exe).read_text(errors="replace").splitlines()[0]
    except (OSError, IndexError):
        return None
    return first[2:].strip().split()[0] if first.startswith("#!") else None


def candidates() -> list[str]:
    out = []
    info = HERE / "blendslam_build.json"
    if info.is_file():
        try:
            out.append(json.loads(info.read_text()).get("python") or "")
        except ValueError:
            pass
    out += [os.environ.get("BLENDSLAM_PYTHON", ""), _from_entry_point() or "", str(HERE.parent / ".venv" / "bin" / "python")]
    return [c for c in out if c]


def check_python(path: str) -> str:
    """``path`` if it runs and imports blendslam, else raise PythonError (results are cached)."""
    if path in _checked:
        if _checked[path] is None:
            return path
        raise PythonError(_checked[path])
    if not path or not Path(path).is_file():
        raise PythonError(f"Python interpreter '{path}' not found: set the one with blendslam installed in "
                          "Preferences > Add-ons > blendslam")
    try:
        p = subprocess.run([path, "-c", "import blendslam.cli"], capture_output=True, text=True, timeout=120)
        err = None if p.returncode == 0 else (p.stderr.strip().splitlines() or ["failed"])[-1]
    except (OSError, subprocess.TimeoutExpired) as e:
        err = f"{type(e).__name__}: {e}"
    _checked[path] = err and (f"'{path}' cannot run blendslam ({err}): choose the interpreter of the environment "
                              "blendslam is installed in")
    if err is not None:
        raise PythonError(_checked[path])
    return path


def addon_prefs(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon is not None else None


def python_path(context=None) -> str:
    """The interpreter to run blendslam with: the preference if set, else the first candidate that works."""
    prefs = addon_prefs(context)
    if prefs is not None and prefs.python_path:
        return check_python(bpy.path.abspath(prefs.python_path))
    for c in candidates():
        try:
            return check_python(c)
        except PythonError:
            continue
    raise PythonError("no Python with blendslam found: set it in Preferences > Add-ons > blendslam")


def output_folder(context=None) -> Path:
    prefs = addon_prefs(context)
    folder = bpy.path.abspath(prefs.default_output) if prefs is not None and prefs.default_output else ""
    return Path(folder) if folder else Path.home() / "blendslam"


class BLENDSLAM_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python_path: bpy.props.StringProperty(
        name="Python", subtype="FILE_PATH",
        description="The Python interpreter that has blendslam installed (empty: found automatically)")
    default_output: bpy.props.StringProperty(
        name="Output folder", subtype="DIR_PATH",
        description="Where generated sequences and runs go by default (empty: ~/blendslam)")

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "python_path")
        try:
            found = python_path(context)
            col.label(text=f"Using {found}", icon="CHECKMARK")
        except PythonError as e:
            col.label(text=str(e), icon="ERROR")
        col.prop(self, "default_output")


classes = (BLENDSLAM_AP_preferences,)
