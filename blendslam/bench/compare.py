"""``blendslam bench compare OLD NEW``: the regression check. Over the jobs both bench folders hold
(matched by job id: the same sequence, system and settings), per system, variant and metric: the
change of the median, and the sequences that got worse by more than the suite's threshold
(``[compare.thresholds]``: worse by more than max(abs, rel x |old|)). Something regressed (exit
code 1) when a median or a sequence got worse beyond its threshold, or a job that succeeded in OLD
failed or is missing in NEW.
"""

from __future__ import annotations

import math

import numpy as np

from blendslam.bench.report import better, fmt, label, load_bench
from blendslam.bench.suite import thresholds_of


def _worse_by(key: str, old: float, new: float) -> float:
    """How much worse ``new`` is than ``old`` (> 0: worse), in the metric's own units."""
    return new - old if better(key) == "low" else old - new


def compare(old_dir, new_dir) -> dict:
    _, old_jobs, old_res, _ = load_bench(old_dir)
    _, new_jobs, new_res, new_suite = load_bench(new_dir)
    th = thresholds_of(new_suite, f"{new_dir}/suite.toml")
    common = [j for j in new_jobs if j["id"] in {o["id"] for o in old_jobs}]
    out = {"old": str(old_dir), "new": str(new_dir), "jobs_compared": 0, "regressed": False, "rows": [],
           "failures": [], "missing": []}
    for j in common:
        o, n = old_res.get(j["id"]), new_res.get(j["id"])
        if o is None or o.get("status") != "ok":
            continue
        if n is None:
            out["missing"].append(j["id"])
            continue
        if n.get("status") != "ok":
            out["failures"].append({"job": j["id"], "error": n.get("error")})
            continue
        out["jobs_compared"] += 1
    names = sorted({j["name"] for j in common})
    for name in names:
        pairs = [(old_res[j["id"]], new_res[j["id"]]) for j in common if j["name"] == name
                 and old_res.get(j["id"], {}).get("status") == "ok" and new_res.get(j["id"], {}).get("status") == "ok"]
        variants = []
        for o, _ in pairs:
            variants += [v for v in o["variants"] if v not in variants]
        for v in variants:
            for k, t in th.items():
                vals = [(o["job"]["label"], o["variants"].get(v, {}).get(k), n["variants"].get(v, {}).get(k))
                        for o, n in pairs]
                vals = [(lab, a, b) for lab, a, b in vals if a is not None and b is not None
                        and math.isfinite(a) and math.isfinite(b)]
                if not vals:
                    continue
                mo, mn = float(np.median([a for _, a, _ in vals])), float(np.median([b for _, _, b in vals]))
                tol = lambda a: max(t["abs"], t["rel"] * abs(a))  # noqa: E731
                worse = [{"sequence": lab, "old": a, "new": b} for lab, a, b in vals if _worse_by(k, a, b) > tol(a)]
                med_worse = _worse_by(k, mo, mn) > tol(mo)
                row = {"system": name, "variant": v, "metric": k, "old_median": mo, "new_median": mn,
                       "change": mn - mo, "median_regressed": med_worse, "worse": worse, "n": len(vals)}
                out["rows"].append(row)
                if med_worse or worse:
                    out["regressed"] = True
    if out["failures"] or out["missing"]:
        out["regressed"] = True
    return out


def print_compare(res: dict, stream) -> None:
    print(f"compare {res['old']} -> {res['new']}: {res['jobs_compared']} jobs in both", file=stream)
    w = max([len(f"{r['system']}/{r['variant']}") for r in res["rows"]] + [10])
    print(f"{'system/variant':<{w}}  {'metric':<20} {'old':>9} {'new':>9}  worse sequences", file=stream)
    for r in res["rows"]:
        flag = " REGRESSED" if r["median_regressed"] else ""
        seqs = ", ".join(f"{x['sequence']} ({fmt(r['metric'], x['old'])} -> {fmt(r['metric'], x['new'])})"
                         for x in r["worse"])
        print(f"{r['system'] + '/' + r['variant']:<{w}}  {label(r['metric'])[:20]:<20} "
              f"{fmt(r['metric'], r['old_median']):>9} {fmt(r['metric'], r['new_median']):>9}{flag}  {seqs}",
              file=stream)
    for f in res["failures"]:
        print(f"FAILED in new: {f['job']}: {f['error']}", file=stream)
    for m in res["missing"]:
        print(f"missing in new: {m}", file=stream)
    print("regressed" if res["regressed"] else "no regression", file=stream)
