"""Generate a sequence; runs unchanged as

    python synth/generate_script.py indoor --out seq ...                     (the bpy module)
    blender -b --python synth/generate_script.py -- indoor --out seq ...    (a Blender >= 4.2 binary)

Inside a Blender binary the project and its Python packages (numpy is Blender's own; OpenEXR and
opencv come from the project's virtual environment) are put on sys.path first. Blender 4.2 - 5.0
bundle Python 3.11, the same as the project's environment.
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _argv():
    argv = sys.argv
    if "--" in argv:  # blender -b --python X.py -- args
        return argv[argv.index("--") + 1:]
    return argv[1:]


def _add_paths():
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    import glob

    venv = os.environ.get("BLENDSLAM_VENV", os.path.join(ROOT, ".venv"))
    tag = f"python{sys.version_info.major}.{sys.version_info.minor}"
    for site in glob.glob(os.path.join(venv, "lib", tag, "site-packages")):
        if site not in sys.path:
            sys.path.append(site)  # after Blender's own packages: Blender's numpy and bpy win


if __name__ == "__main__":
    _add_paths()
    from synth.cli import main

    code = main(_argv(), prog="generate_script.py")
    if code:
        sys.exit(code)
