"""``blendslam addon ...`` and ``blendslam blender ...`` (the Blender add-on's commands).

    blendslam addon build --out DIR            the installable extension zip (validated by Blender's own tool)
    blendslam addon validate [PATH]            Blender's validator on a zip or the add-on folder
    blendslam blender import --run RUN [--data SEQ] --out scene.blend [--render preview.png]
    blendslam blender export --run RUN [--data SEQ] --out bundle.npz    (what the add-on calls)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from slam_core.errors import BlendslamError

ROOT = Path(__file__).resolve().parents[1]
ADDON_DIR = ROOT / "blender_addon"
BUILD_INFO = "blendslam_build.json"  # written into the zip: the interpreter that built it (the add-on's default)


def add_parsers(sub) -> None:
    """Register the ``addon`` and ``blender`` subcommands on the top-level subparsers."""
    a = sub.add_parser("addon", help="the Blender add-on: build the installable zip, validate it")
    asub = a.add_subparsers(dest="addon_command", required=True, parser_class=type(a))
    b = asub.add_parser("build", help="build the extension zip into --out")
    b.add_argument("--out", required=True, help="output folder")
    v = asub.add_parser("validate", help="run Blender's extension validator")
    v.add_argument("path", nargs="?", default=str(ADDON_DIR), help="zip or add-on folder (default: the add-on source)")
    bl = sub.add_parser("blender", help="build Blender scenes from runs without a window")
    bsub = bl.add_subparsers(dest="blender_command", required=True, parser_class=type(a))
    i = bsub.add_parser("import", help="a run (map, trajectory, ground truth) as a .blend and a preview PNG")
    i.add_argument("--run", required=True, help="run folder (docs/run-format.md)")
    i.add_argument("--data", default=None, help="the run's sequence (default: the one its config.json names)")
    i.add_argument("--out", required=True, help="the .blend to write")
    i.add_argument("--render", default=None, metavar="PNG", help="also render a preview PNG")
    i.add_argument("--resolution", default="800x500", help="preview WIDTHxHEIGHT (default 800x500)")
    i.add_argument("--samples", type=int, default=16, help="Cycles samples for the preview (default 16)")
    i.add_argument("--points", action="store_true", help="draw the Gaussians as points, not ellipsoids")
    i.add_argument("--no-scene-points", dest="scene_points", action="store_false",
                   help="leave out the ground-truth surface samples")
    i.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    e = bsub.add_parser("export", help="a run (or a bare 3DGS .ply) as the array bundle the add-on imports (.npz)")
    e.add_argument("--run", required=True, help="a run folder, or a .ply Gaussian map")
    e.add_argument("--data", default=None)
    e.add_argument("--out", required=True, help="the .npz to write")
    e.add_argument("--scene-points", action="store_true", help="include the ground-truth surface samples")
    y = bsub.add_parser("ply", help="the Gaussians the add-on exported (.npz) as a map PLY the core loads")
    y.add_argument("--bundle", required=True, help="the add-on's .npz (means scales rotations colors opacities)")
    y.add_argument("--out", required=True, help="the .ply to write")
    y.add_argument("--sh-degree", type=int, choices=[0, 1, 2, 3], default=0, help="SH degree (default 0)")


def blender_ext_script() -> Path:
    """Blender's extension tool (validate / build), shipped inside the bpy module."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise BlendslamError("the bpy module is not installed: Blender's extension validator comes with it")
    hits = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        raise BlendslamError(f"blender_ext.py not found under {Path(spec.origin).parent}")
    return hits[-1]


def _blender_ext(*args) -> tuple[int, str]:
    import subprocess

    p = subprocess.run([sys.executable, str(blender_ext_script()), *map(str, args)], capture_output=True, text=True)
    return p.returncode, (p.stdout + p.stderr).strip()


def validate(path) -> str:
    rc, out = _blender_ext("validate", path)
    if rc != 0 or "error" in out.lower():
        raise BlendslamError(f"{path}: the extension does not validate: {out.splitlines()[-1] if out else rc}")
    return out


def build_addon(out_dir) -> Path:
    """Copy the add-on with a build-info file naming this interpreter, build the zip with Blender's own
    tool, validate it. Returns the zip's path."""
    import shutil
    import tempfile
    import tomllib

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = tomllib.loads((ADDON_DIR / "blender_manifest.toml").read_text())
    zip_path = (out_dir / f"{manifest['id']}-{manifest['version']}.zip").resolve()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / manifest["id"]
        shutil.copytree(ADDON_DIR, src, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", BUILD_INFO))
        (src / BUILD_INFO).write_text(json.dumps({"python": sys.executable, "repo": str(ROOT)}, indent=2) + "\n")
        from slam_core.io.atomic import atomic_path

        with atomic_path(zip_path) as tmp_zip:  # built and validated aside: never half a zip at --out
            rc, out = _blender_ext("build", "--source-dir", src, "--output-filepath", tmp_zip)
            if rc != 0:
                raise BlendslamError(f"building the extension failed: {out.splitlines()[-1] if out else rc}")
            validate(tmp_zip)
    return zip_path


def _parse_resolution(text: str) -> tuple[int, int]:
    from synth.config import parse_resolution

    return parse_resolution(text)


def main(a) -> int:
    if a.command == "addon":
        if a.addon_command == "build":
            z = build_addon(a.out)
            print(f"built and validated: {z}")
            return 0
        print(validate(a.path))
        return 0
    if a.blender_command == "export":
        from blendslam.blender_bundle import export_bundle, write_bundle

        p = write_bundle(export_bundle(a.run, a.data, scene_points=a.scene_points), a.out)
        print(f"bundle: {p}")
        return 0
    if a.blender_command == "ply":
        from blendslam.blender_bundle import ply_from_map_bundle

        n = ply_from_map_bundle(a.bundle, a.out, sh_degree=a.sh_degree)
        print(f"wrote {n} Gaussians to {a.out}")
        return 0
    from blender_addon.bundle import BundleError
    from blender_addon.importers import ImportFailure
    from blendslam.blender_headless import build_blend, print_summary, to_json

    try:
        res = build_blend(a.run, a.out, a.data, a.render, _parse_resolution(a.resolution), a.samples,
                          scene_points=a.scene_points, ellipsoids=False if a.points else None)
    except (BundleError, ImportFailure) as e:
        raise BlendslamError(str(e)) from None
    print_summary(res)
    if a.json:
        print(to_json(res))
    return 0
