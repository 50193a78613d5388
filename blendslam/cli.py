"""``blendslam <command>``. Every BlendslamError becomes one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError, error_line
from slam_core.monoem.config import BASELINES as MONOEM_BASELINES
from slam_core.s3po.config import ABLATIONS
from slam_core.s3po.config import BASELINES as S3PO_BASELINES
from slam_core.slam.driver import SYSTEMS


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


class _SubParser(_Parser):
    """A command's parser: an argument it does not know is its error ("blendslam query: error: ..."),
    not the top-level parser's."""

    def parse_known_args(self, args=None, namespace=None):
        ns, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}"
                       + (" (a value that starts with '-' goes after '--', or as --text=VALUE)"
                          if any(x.startswith("-") for x in extras) else ""))
        return ns, extras


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {v}")
        return v

    return parse


def _float_in(low: float, high: float, low_open: bool = False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (low < v if low_open else low <= v) or not v <= high:  # NaN fails both
            raise argparse.ArgumentTypeError(f"must be in {'(' if low_open else '['}{low:g}, {high:g}], got {text}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    from synth.cli import add_generate_arguments

    p = _Parser(prog="blendslam", description="Synthetic ground truth and Gaussian-map monocular SLAM for Blender.")
    p.add_argument("--version", action=_Version, nargs=0, help="print the versions of blendslam and what it runs on")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_SubParser)
    g = sub.add_parser("generate", help="render a labelled indoor or outdoor sequence")
    add_generate_arguments(g)
    d = sub.add_parser("demo", help="the demo: a short indoor sequence and its contact sheet")
    d.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    d.add_argument("--frames", type=int, default=12)
    d.add_argument("--resolution", default="320x240")
    d.add_argument("--seed", type=int, default=1)
    c = sub.add_parser("contact-sheet", help="a PNG of RGB / depth / labels of a sequence")
    c.add_argument("data", help="sequence folder")
    c.add_argument("--out", required=True, help="PNG path")
    c.add_argument("--frames", type=_int_at_least(1), default=4, help="how many frames (spread over the sequence)")
    e = sub.add_parser("eval-traj", help="ATE / RPE of an estimated trajectory against ground truth (like evo_ape)")
    e.add_argument("gt", help="ground-truth trajectory (TUM or KITTI)")
    e.add_argument("est", help="estimated trajectory (TUM or KITTI)")
    e.add_argument("--align", default="sim3", choices=["se3", "sim3", "none"])
    e.add_argument("--format", default="auto", choices=["auto", "tum", "kitti"])
    e.add_argument("--max-dt", type=_float_in(0.0, float("inf"), low_open=True), default=0.01,
                   help="timestamp association tolerance (s, > 0)")
    e.add_argument("--delta", type=_int_at_least(1), default=1,
                   help="RPE frame distance (>= 1, fewer than the matched poses)")
    e.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    x = sub.add_parser("export-prior", help="run a geometry prior over a sequence, write the precomputed format")
    x.add_argument("--data", required=True, help="sequence folder")
    x.add_argument("--prior", default="simulated:mapanything",
                   help="simulated:PROFILE | sensor | mapanything[:CKPT] | mast3r[:CKPT] | dust3r[:CKPT]")
    x.add_argument("--out", required=True, help="output folder")
    x.add_argument("--seed", type=int, default=0)
    x.add_argument("--force", action="store_true", help="replace a finished prior folder whole")
    x.add_argument("--quiet", action="store_true")
    xp = sub.add_parser("export", help="a sequence or a run as nerfstudio / COLMAP / KITTI / TUM (docs/formats.md)",
                        description="Write a sequence (its ground-truth poses) or a run folder (its estimated poses, "
                                    "its frames and its map's points) in another tool's layout.")
    xp.add_argument("src", help="a sequence folder or a run folder")
    xp.add_argument("--format", required=True, choices=["nerfstudio", "colmap", "kitti", "tum"])
    xp.add_argument("--out", required=True, help="output folder")
    xp.add_argument("--data", default=None, help="a run's sequence (default: the one its config.json names)")
    xp.add_argument("--align", default="none", choices=["none", "se3", "sim3"],
                    help="a run: move its poses and map into the ground-truth world first (sim3 also writes depth)")
    xp.add_argument("--every", type=_int_at_least(1), default=1, help="every N-th frame (default 1)")
    xp.add_argument("--max-points", type=_int_at_least(0), default=200_000,
                    help="points in points.ply / points3D.txt, a random subset (default 200000; 0 = all)")
    xp.add_argument("--tracks", action="store_true",
                    help="colmap: each point's observations (a depth test per image; needs metric depth)")
    xp.add_argument("--kitti-sequence", default="00", help="kitti: the sequence name (default 00)")
    xp.add_argument("--force", action="store_true", help="replace a finished export folder whole")
    xp.add_argument("--quiet", action="store_true")
    xp.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    u = sub.add_parser("imu", help="simulate an IMU from a sequence's ground-truth trajectory into SEQ/imu0 (EuRoC CSV, Kalibr yaml)")
    u.add_argument("data", help="sequence folder (any kind with ground-truth poses)")
    u.add_argument("--rate", type=_float_in(0.0, 1e5, low_open=True), default=200.0, help="samples per second (default 200)")
    u.add_argument("--seed", type=int, default=0)
    u.add_argument("--noise-scale", type=_float_in(0.0, 1e3), default=1.0,
                   help="times the EuRoC ADIS16448 noise densities and random walks (0: noise-free; default 1)")
    u.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    v = sub.add_parser("eval", help="evaluate a run folder against its sequence (writes metrics.json and plots)")
    v.add_argument("--run", required=True, help="run folder (docs/run-format.md)")
    v.add_argument("--data", required=True, help="the sequence the run was made on")
    v.add_argument("--align", default="sim3", choices=["se3", "sim3", "none"])
    v.add_argument("--lpips", default=None, choices=["alex", "vgg"],
                   help="also LPIPS of the held-out renders (needs torchvision's backbone weights in torch's hub cache)")
    v.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    r = sub.add_parser("run", help="run a SLAM system over a sequence into a run folder")
    r.add_argument("system", choices=list(SYSTEMS), help="monoem (MonoEM-GS, indoor) or s3po (S3PO-GS, outdoor)")
    r.add_argument("--data", required=True, help="sequence folder")
    r.add_argument("--out", required=True, help="run folder")
    r.add_argument("--prior", default=None, help="auto (default) | simulated:PROFILE | sensor | precomputed:DIR | mapanything ...")
    r.add_argument("--features", default=None, help="auto (default) | labels | dinov3 | none")
    r.add_argument("--config", default=None, metavar="FILE",
                   help="start from a config file: a run's config.json or a JSON object of options (blendslam config "
                        "SYSTEM lists them); --prior / --features / --frames / --seed / --set override it")
    r.add_argument("--baseline", action="append", choices=sorted({*MONOEM_BASELINES, *S3PO_BASELINES}), default=None,
                   help="also run a baseline (repeatable; monoem: naive, icp-append; s3po: naive), evaluated side by side")
    r.add_argument("--ablate", action="append", default=None,
                   choices=list(ABLATIONS),
                   help="s3po: also run the system without this component (repeatable), evaluated side by side")
    r.add_argument("--frames", type=int, default=None, help="only the first N frames (default: all)")
    r.add_argument("--seed", type=int, default=None, help="the run's seed (default 0)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    r.add_argument("--sh-degree", type=int, choices=[0, 1, 2, 3], default=None,
                   help="map.ply's spherical-harmonics degree (default 0, colour only; 3 for the INRIA 3DGS code)")
    r.add_argument("--force", action="store_true", help="replace a finished (or interrupted) run folder whole")
    r.add_argument("--resume", action="store_true",
                   help="finish an interrupted run: finished variants are kept, the current one continues from its "
                        "last checkpoint")
    r.add_argument("--checkpoint-every", type=int, default=10, metavar="N",
                   help="save the running system's state every N frames, for --resume (default 10; 0 = never)")
    r.add_argument("--live-every", type=_int_at_least(0), default=0, metavar="N",
                   help="every N frames a snapshot of the map and trajectory so far in RUN/live (the add-on's live "
                        "view; removed when the run ends; default 0 = none)")
    r.add_argument("--json", action="store_true")
    r.add_argument("--quiet", action="store_true")
    o = sub.add_parser("config", help="list a SLAM system's options (for --set KEY=VALUE and --config files)",
                       description="blendslam config [show] SYSTEM: every option with its type, default, rule and meaning.")
    o.add_argument("system", choices=list(SYSTEMS))
    o.add_argument("--json", action="store_true", help="print the options as one JSON object, the last line")
    q = sub.add_parser("query", help="score a run's Gaussians against a text query")
    q.add_argument("--run", required=True)
    q.add_argument("text", nargs="?", default=None,
                   help="the text query (one that starts with '-' goes after '--', or use --text=TEXT)")
    q.add_argument("--text", dest="text_opt", default=None, metavar="TEXT", help="the text query, as an option")
    q.add_argument("--threshold", type=_float_in(-1.0, 1.0), default=0.5, help="cosine threshold in [-1, 1]")
    q.add_argument("--classes", default=None, help="comma-separated names: assign each Gaussian its best class")
    q.add_argument("--json", action="store_true")
    b = sub.add_parser("bench", help="run a suite of sequences x systems (then: bench report DIR, bench compare OLD NEW)",
                       description="blendslam bench SUITE --out DIR runs a suite (a built-in name: smoke, indoor, "
                                   "outdoor, or a .toml file; docs/benchmarks.md); the same command resumes an "
                                   "interrupted one. blendslam bench report DIR writes report.md / report.html; "
                                   "blendslam bench compare OLD NEW exits 1 when NEW regressed.")
    add_bench_run_arguments(b)
    from blendslam.blender_cli import add_parsers as add_blender_parsers

    add_blender_parsers(sub)
    return p


def add_bench_run_arguments(b) -> None:
    b.add_argument("suite", help="a built-in suite (smoke, indoor, outdoor) or a suite .toml file")
    b.add_argument("--out", required=True, help="the bench folder (results, runs, logs, report)")
    b.add_argument("--workers", type=_int_at_least(1), default=1, help="jobs at once, as local processes (default 1)")
    b.add_argument("--threads", type=_int_at_least(1), default=None,
                   help="threads per job (default: the cores / --workers; 1 on Ray)")
    b.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the jobs as Ray tasks: on the cluster at ADDRESS (or 'auto'), else a local Ray")
    b.add_argument("--ray-retries", type=_int_at_least(0), default=3, help="Ray retries of a job whose worker died")
    b.add_argument("--cache", default=None,
                   help="the sequence cache, shared between suites (default $BLENDSLAM_CACHE or ~/.cache/blendslam/sequences)")
    b.add_argument("--force", action="store_true", help="replace what --out holds and run every job again")
    b.add_argument("--retry-failed", action="store_true", help="run the jobs recorded as failed again")
    b.add_argument("--quiet", action="store_true", help="no progress bar (the per-job lines stay)")
    b.add_argument("--json", action="store_true", help="print the aggregate as one JSON object, the last line")


def _bench_parsers():
    rp = _SubParser(prog="blendslam bench report", description="a bench folder's report: report.md and report.html")
    rp.add_argument("dir", help="the bench folder")
    rp.add_argument("--json", action="store_true", help="print the aggregate as one JSON object, the last line")
    cp = _SubParser(prog="blendslam bench compare",
                    description="regressions of NEW against OLD (exit code 1 when something regressed)")
    cp.add_argument("old", help="the reference bench folder")
    cp.add_argument("new", help="the bench folder to check")
    cp.add_argument("--json", action="store_true", help="print the comparison as one JSON object, the last line")
    return rp, cp


def _bench(a) -> int:
    import signal

    from blendslam.bench.runner import run_suite
    from blendslam.bench.suite import load_suite

    suite = load_suite(a.suite)
    if a.ray is not None and a.workers != 1:
        raise BlendslamError("--workers is for local processes; on Ray the cluster's CPUs decide (use --threads)")
    if a.force and a.retry_failed:
        raise BlendslamError("--force already runs every job again; drop --retry-failed")
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a terminated bench stops like Ctrl-C
    summary = run_suite(suite, a.out, workers=a.workers, ray=a.ray or None, use_ray=a.ray is not None, threads=a.threads,
              cache=a.cache, force=a.force, retry_failed=a.retry_failed, progress=not a.quiet,
              ray_retries=a.ray_retries)
    if a.json:
        from blendslam.bench.report import report_data

        d = report_data(a.out)
        d.pop("_jobs")
        d.pop("_results")
        print(json.dumps(d, default=float))
    return 1 if summary["failed"] else 0  # the suite went on past a failed job; the exit code says so


def _bench_report(argv) -> int:
    from slam_core.io.outdir import locked

    from blendslam.bench.report import write_report

    a = _bench_parsers()[0].parse_args(argv)
    if not Path(a.dir, "jobs.json").is_file():
        raise BlendslamError(f"{a.dir}: not a bench folder (no jobs.json; made by blendslam bench SUITE --out DIR)")
    with locked(a.dir, "bench"):
        d = write_report(a.dir)
    print(f"bench {d['suite']}: {d['done']} of {d['jobs']} jobs, {d['failed']} failed")
    for name, agg in d["aggregate"].items():
        for v, row in agg["variants"].items():
            bits = [f"{k} {row[k]['median']:.4g} (worst {row[k]['worst']:.4g})" for k in d["metrics"][:4] if k in row]
            print(f"  {name}/{v}: " + ", ".join(bits))
    print(f"report: {Path(a.dir) / 'report.md'}, {Path(a.dir) / 'report.html'}")
    if a.json:
        print(json.dumps(d, default=float))
    return 0


def _bench_compare(argv) -> int:
    from blendslam.bench.compare import compare, print_compare

    a = _bench_parsers()[1].parse_args(argv)
    res = compare(a.old, a.new)
    print_compare(res, sys.stdout)
    if a.json:
        print(json.dumps(res, default=float))
    return 1 if res["regressed"] else 0


class _Version(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):  # computed only when asked for
        print(_version_line())
        parser.exit(0)


def _version_line() -> str:
    from importlib.metadata import PackageNotFoundError, version

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    from blendslam.bench.jobs import git_commit

    commit = git_commit()
    return (f"blendslam {v('blendslam')}" + (f" (commit {commit})" if commit else "")
            + f"; Python {sys.version.split()[0]}, numpy {v('numpy')}, torch {v('torch')}, bpy {v('bpy')}")


def _config(a) -> int:
    from slam_core.slam.driver import get_system

    spec = get_system(a.system)
    opts = spec.config.options()
    w = max(len(o["name"]) for o in opts)
    print(f"{spec.title} options ({spec.config.__name__}): blendslam run {a.system} --set NAME=VALUE, or a --config file")
    for o in opts:
        rule = f" {o['rule']}" if o["rule"] else ""
        print(f"  {o['name']:<{w}}  {o['type']:<5} = {json.dumps(o['default'])}{rule}"
              + (f"   {o['note']}" if o["note"] else ""))
    if a.json:
        print(json.dumps({"system": a.system, "config": spec.config.__name__, "options": opts}, default=list))
    return 0


def _parse_sets(items):
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        k = k.strip()
        if not sep or not k:
            raise BlendslamError(f"--set takes KEY=VALUE, got {it!r}")
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def _run(a) -> int:
    from slam_core.slam.driver import get_system, make_config, run_variants

    spec = get_system(a.system)
    base = spec.config.overrides_from_file(a.config) if a.config else None
    sets = _parse_sets(a.set + ([f"sh_degree={a.sh_degree}"] if a.sh_degree is not None else []))
    cfg = make_config(a.system, prior=a.prior, features=a.features, max_frames=a.frames, seed=a.seed,
                      sets=sets, base=base)
    spec.variants(cfg, tuple(a.baseline or ()), tuple(a.ablate or ()))  # bad combinations fail before any work
    if a.checkpoint_every < 0:
        raise BlendslamError(f"--checkpoint-every must be >= 0, got {a.checkpoint_every}")
    if a.force and a.resume:
        raise BlendslamError("--force and --resume exclude each other")
    table = run_variants(a.system, a.data, a.out, cfg, baselines=a.baseline or (), ablations=a.ablate or (),
                         progress=not a.quiet, force=a.force, resume=a.resume, checkpoint_every=a.checkpoint_every,
                         live_every=a.live_every)
    keys = ["ate_rmse_m", "ate_pct_path", "scale_error", "scale_drift", "accuracy_m", "completion_m", "f1_5cm",
            "f1_20cm", "normal_consistency", "psnr", "ssim", "miou", "gaussians", "keyframes", "lost", "ms_per_frame"]
    keys = [k for k in keys if any(k in r for r in table.values())]
    w = max(12, *(len(n) + 1 for n in table))
    print(f"{'':<{w}}" + "".join(f"{k[:12]:>13}" for k in keys))
    for name, r in table.items():
        print(f"{name:<{w}}" + "".join(f"{r.get(k, float('nan')):>13.4f}" for k in keys))
    if a.json:
        print(json.dumps({name: {k: v for k, v in r.items() if k != "plots"} for name, r in table.items()}))
    return 0


def _query(a) -> int:
    from slam_core.io.atomic import write_atomic, write_text_atomic
    from slam_core.io.outdir import locked, require_complete
    from slam_core.monoem.query import assign_classes, load_features, score, text_encoder_for

    if a.text is not None and a.text_opt is not None:
        raise BlendslamError("give the text query once: as an argument or as --text, not both")
    text = a.text if a.text_opt is None else a.text_opt
    names = None
    if a.classes is not None:
        names = [n.strip() for n in a.classes.split(",") if n.strip()]
        if not names:
            raise BlendslamError(f"--classes {a.classes!r} names no class (comma-separated names, e.g. wall,floor)")
        if len(set(names)) != len(names):
            raise BlendslamError(f"--classes names {sorted({n for n in names if names.count(n) > 1})[0]!r} twice")
        if text is not None:
            raise BlendslamError("give a text query or --classes, not both")
    elif text is None:
        raise BlendslamError("give a text query or --classes")
    elif not text.strip():
        raise BlendslamError("the text query is empty")
    require_complete(a.run, "run")
    gm, F = load_features(a.run)
    if len(gm) == 0:
        raise BlendslamError(f"{Path(a.run) / 'map.ply'}: the map has no Gaussians to query")
    enc = text_encoder_for(a.run)
    out = Path(a.run) / "query"
    with locked(a.run, "run"):  # adding to a finished run: one writer at a time, files renamed into place
        out.mkdir(exist_ok=True)
        if names:
            best, sim = assign_classes(F, enc, names)
            counts = {n: int((best == i).sum()) for i, n in enumerate(names)}
            write_atomic(out / "classes.npy", lambda p: np.save(p, best))
            write_text_atomic(out / "classes.json", json.dumps({"names": names, "counts": counts}, indent=2))
            for n, c in counts.items():
                print(f"  {n:<20} {c:>7} Gaussians")
            result = {"classes": names, "counts": counts}
        else:
            s = score(F, enc.encode([text])[0])
            hit = s >= a.threshold
            write_atomic(out / "scores.npy", lambda p: np.save(p, s))
            print(f"'{text}': {int(hit.sum())} of {len(s)} Gaussians at cosine >= {a.threshold} (max {s.max():.3f})")
            result = {"query": text, "threshold": a.threshold, "matches": int(hit.sum()), "gaussians": len(s),
                      "max_score": float(s.max()),
                      "centroid": gm.means.numpy()[hit].mean(0).tolist() if hit.any() else None}
    if a.json:
        print(json.dumps(result))
    return 0


def _eval_run(a) -> int:
    import json

    from slam_core.data import open_sequence
    from slam_core.metrics.evaluate import evaluate_run

    from slam_core.io.outdir import locked, require_complete

    require_complete(a.run, "run")
    seq = open_sequence(a.data)
    with locked(a.run, "run"):
        res = evaluate_run(a.run, seq, align=a.align, lpips=a.lpips)
    rows = [("ATE rmse (m)", "ate_rmse_m"), ("RPE trans (m)", "rpe_trans_m"), ("RPE rot (deg)", "rpe_rot_deg"),
            ("scale error", "scale_error"), ("accuracy (m)", "accuracy_m"), ("completion (m)", "completion_m"),
            ("F1 @ 5 cm", "f1_5cm"), ("F1 @ 20 cm", "f1_20cm"), ("normal consistency", "normal_consistency"),
            ("PSNR (dB)", "psnr"), ("SSIM", "ssim"), ("LPIPS", "lpips"), ("mIoU", "miou"), ("f-mIoU", "fmiou")]
    print(f"evaluation of {a.run} on {a.data}")
    for label, key in rows:
        if key in res:
            print(f"  {label:<20} {res[key]:.4f}")
    for p in res.get("plots", []):
        print(f"  plot: {Path(a.run) / p}")
    if a.json:
        print(json.dumps(res))
    return 0


def _imu(a) -> int:
    from synth.imu import EUROC_NOISE, ImuConfig, ImuError, imu_for_sequence

    cfg = ImuConfig(rate=a.rate, seed=a.seed, **{k: v * a.noise_scale for k, v in EUROC_NOISE.items()})
    try:
        d = imu_for_sequence(a.data, cfg)
    except ImuError as e:
        raise BlendslamError(str(e)) from None
    print(f"wrote a simulated IMU: {len(d.t)} samples at {a.rate:g} Hz over {d.t[-1] - d.t[0]:.2f} s to "
          f"{Path(a.data) / 'imu0'}")
    if a.json:
        print(json.dumps({"samples": len(d.t), "rate": a.rate, "duration_s": float(d.t[-1] - d.t[0]),
                          "out": str(Path(a.data) / "imu0"), **cfg.noise(), "seed": a.seed}))
    return 0


def _export(a) -> int:
    from slam_core.io.export import export

    if a.kitti_sequence and not a.kitti_sequence.replace("_", "").isalnum():
        raise BlendslamError(f"--kitti-sequence {a.kitti_sequence!r}: letters, digits and '_' only")
    res = export(a.src, a.format, a.out, data=a.data, align=a.align, every=a.every, max_points=a.max_points,
                 tracks=a.tracks, kitti_name=a.kitti_sequence, force=a.force, progress=not a.quiet)
    print(f"exported {res['frames']} frames of {a.src} as {a.format} to {a.out} (poses: {res['poses']}"
          f"{', %d points' % res['points'] if res['points'] else ''}"
          f"{', %d depth frames' % res['depth_frames'] if res.get('depth_frames') else ''})")
    for n in res["notes"]:
        print(f"  note: {n}")
    if res.get("depth_clipped_px"):
        print(f"  note: {res['depth_clipped_px']} depth pixels beyond the format's 16-bit range written as invalid (0)")
    if a.json:
        print(json.dumps(res))
    return 0


def _export_prior(a) -> int:
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.priors.export import export_prior

    from slam_core.io.outdir import OutputFolder

    seq = open_sequence(a.data)
    prior = make_prior(a.prior, seed=a.seed)
    with OutputFolder(a.out, "prior", force=a.force, info={"prior": a.prior}) as od:
        frames = export_prior(seq, prior, a.out, progress=not a.quiet)
        od.complete(frames=len(frames))
    print(f"wrote the {a.prior} prior of {len(frames)} frames to {a.out}")
    return 0


def _eval_traj(a) -> int:
    import json

    from slam_core.metrics.trajectory import evaluate_trajectory, read_trajectory

    tg, Tg = read_trajectory(a.gt, a.format)
    te, Te = read_trajectory(a.est, a.format, unique_stamps=True)  # two estimated poses for one time: refused
    kitti = a.format == "kitti" or (a.format == "auto" and len(tg) == len(te) and np.array_equal(tg, np.arange(len(tg))))
    m = evaluate_trajectory(tg, Tg, te, Te, align=a.align, max_dt=a.max_dt, delta=a.delta, associate=not kitti,
                            names=(str(a.gt), str(a.est)))
    print(f"ATE ({a.align} aligned, {m.n_pairs} poses): rmse {m.ate_rmse_m:.6f} m  mean {m.ate_mean_m:.6f}  "
          f"median {m.ate_median_m:.6f}  max {m.ate_max_m:.6f}")
    print(f"RPE (delta {a.delta}): trans rmse {m.rpe_trans_m:.6f} m  rot rmse {m.rpe_rot_deg:.4f} deg")
    print(f"scale {m.scale:.6f}  (error {m.scale_error:.4%})")
    if a.json:
        print(json.dumps(m.summary()))
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) >= 2 and argv[0] == "bench" and argv[1] in ("report", "compare"):
        return _main_bench_tool(argv[1], argv[2:])
    if len(argv) >= 2 and argv[:2] == ["config", "show"]:  # blendslam config show SYSTEM = blendslam config SYSTEM
        argv = ["config", *argv[2:]]
    p = build_parser()
    a = p.parse_args(argv)
    if not os.environ.get("BLENDSLAM_DEBUG"):  # a failed write's destructor (zipfile) prints no traceback
        sys.unraisablehook = lambda unraisable: None
    try:
        if a.command == "generate":
            from synth.cli import run_generate

            return run_generate(a)
        if a.command == "demo":
            from blendslam.demo import run_demo

            return run_demo(a.out, frames=a.frames, resolution=a.resolution, seed=a.seed)
        if a.command == "run":
            return _run(a)
        if a.command == "query":
            return _query(a)
        if a.command == "eval":
            return _eval_run(a)
        if a.command == "export":
            return _export(a)
        if a.command == "imu":
            return _imu(a)
        if a.command == "export-prior":
            return _export_prior(a)
        if a.command == "eval-traj":
            return _eval_traj(a)
        if a.command == "bench":
            return _bench(a)
        if a.command == "config":
            return _config(a)
        if a.command in ("addon", "blender"):
            from blendslam.blender_cli import main as blender_main

            return blender_main(a)
        if a.command == "contact-sheet":
            from slam_core.data import open_sequence
            from slam_core.viz.contact_sheet import write_contact_sheet

            path = write_contact_sheet(open_sequence(a.data), a.out, n_frames=a.frames)
            print(f"contact sheet: {path}")
            return 0
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (| head): not this command's failure
        sys.stdout = open(os.devnull, "w")
        return 0
    except Exception as e:  # one line, never a traceback (BLENDSLAM_DEBUG=1 shows it)
        if os.environ.get("BLENDSLAM_DEBUG"):
            raise
        code, line = error_line(e, getattr(a, "out", None))
        print(f"blendslam {a.command}: error: {line}", file=sys.stderr)
        return code
    return 2


def _main_bench_tool(tool: str, argv) -> int:
    """``bench report`` / ``bench compare``: the same one-line errors as every command."""
    try:
        return _bench_report(argv) if tool == "report" else _bench_compare(argv)
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        if os.environ.get("BLENDSLAM_DEBUG"):
            raise
        code, line = error_line(e, None)
        print(f"blendslam bench {tool}: error: {line}", file=sys.stderr)
        return code
