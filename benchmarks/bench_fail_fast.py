"""Counted work budgets of failing analyses on a campaign mix, variants side by side.

    python benchmarks/bench_fail_fast.py MIX.json [--variant NAME=JSON ...]
        [--sample N | --stratified FAILED CONVERGED] [--json OUT.json]

``MIX.json`` is written by ``ccm-campaign bench --from-store STORE --save-mix MIX.json``.
Each variant is a ``limits`` mapping applied to the mix's scene (``--variant
off='{"newton_stall": 0, "max_stalled_failures": 0}'``); the first variant is the
baseline. Without ``--variant`` the defaults are compared with the budgets off.
Every design that is not infeasible is analysed under every variant in one process,
alternating the order design by design, without a wall-clock deadline (the counted
budgets decide), so a loaded machine slows every variant alike. Printed per variant:
evaluations by status, the failed analyses' share of the CPU time, the converged share,
Newton iterations, and against the baseline the designs whose status changed and the
largest path difference of designs converged in both (0 where the budgets did not bite).
``--stratified`` picks designs recorded as failed and as converged separately and
weights the shares by the strata's sizes in the mix (failures are few but costly).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from campaign.studies.campaign_mix import FAILED, Mix  # noqa: E402
from solver import analyze  # noqa: E402

#: The budgets this benchmark is about, switched off (the earlier behaviour).
OFF = {"newton_stall": 0, "max_stalled_failures": 0}


def parse_variant(text):
    name, _, spec = text.partition("=")
    if not name or not spec:
        raise SystemExit(f"--variant: expected NAME=JSON, got {text!r}")
    return name, json.loads(spec)


def run(mix, variants):
    """Rows per design: for every variant status, CPU s, iterations, failed increments and path."""
    scenes = mix.scene_objects()
    built = {(name, k): sc.with_changes(limits=limits) for name, limits in variants for k, sc in enumerate(scenes)}
    names = [name for name, _ in variants]
    rows = []
    for i, d in enumerate(mix.designs):
        order = names if i % 2 == 0 else names[::-1]
        row = {"chain": d.chain, "step": d.step, "recorded": d.status}
        for name in order:
            cpu = time.process_time()
            result = analyze(built[(name, d.scene)], d.design, deadline=1e9)
            cpu = time.process_time() - cpu
            row[name] = {"status": result.status.value, "cpu_s": cpu, "reason": result.reason,
                         "iterations": int(result.newton_iterations),
                         "failed_increments": int(result.work.get("failed_increments", 0)),
                         "path": np.asarray(result.path, float).tolist()}
        rows.append(row)
        print(f"{i + 1}/{len(mix.designs)} {d.chain}/{d.step} "
              + " ".join(f"{n}:{row[n]['status']}:{row[n]['cpu_s']:.2f}s:{row[n]['iterations']}it" for n in names),
              file=sys.stderr, flush=True)
    return rows


def stratified(mix, n_failed, n_converged):
    """Evenly spaced designs recorded as failed and as converged, and their weights
    (designs of the stratum in the mix / designs picked), so that weighted sums
    estimate the whole mix's (which has few failures, but costly ones)."""
    picked, weights = [], []
    for statuses, count in ((FAILED, n_failed), (("converged",), n_converged)):
        stratum = mix.with_designs(d for d in mix.designs if d.status in statuses)
        chosen = stratum.subset(count).designs
        picked += chosen
        weights += [len(stratum.designs) / len(chosen)] * len(chosen)
    return mix.with_designs(picked), weights


def summarize(rows, names):
    base = names[0]
    out = {}
    for name in names:
        results = [dict(r[name], weight=r.get("weight", 1.0)) for r in rows]
        total = sum(x["weight"] * x["cpu_s"] for x in results)
        failed = [x for x in results if x["status"] in FAILED]
        converged = [x for x in results if x["status"] == "converged"]
        by_status = {}
        for x in results:
            by_status[x["status"]] = by_status.get(x["status"], 0) + 1
        changed, diffs, identical = [], [], 0
        for r in rows:
            a, b = r[base], r[name]
            if a["status"] != b["status"]:
                changed.append(f"{r['chain']}/{r['step']}: {a['status']} -> {b['status']}")
            elif a["status"] == "converged":
                pa, pb = np.asarray(a["path"]), np.asarray(b["path"])
                if pa.shape == pb.shape:
                    diff = float(np.max(np.abs(pa - pb))) if pa.size else 0.0
                    identical += diff == 0.0
                else:
                    diff = float("inf")  # different path points (an increment cut back)
                diffs.append(diff)
        out[name] = {
            "designs": len(results), "by_status": by_status, "cpu_s": total,
            "failed_share": sum(x["weight"] * x["cpu_s"] for x in failed) / total if total else 0.0,
            "converged_share": (sum(x["weight"] for x in converged) / sum(x["weight"] for x in results)
                                if results else 0.0),
            "failed_mean_cpu_s": float(np.mean([x["cpu_s"] for x in failed])) if failed else 0.0,
            "failed_mean_iterations": float(np.mean([x["iterations"] for x in failed])) if failed else 0.0,
            "converged_mean_cpu_s": float(np.mean([x["cpu_s"] for x in converged])) if converged else 0.0,
            "status_changes": changed,
            "converged_both": len(diffs), "paths_identical": int(identical),
            "paths_other_points": int(np.sum(np.isinf(diffs))),
            "largest_path_difference_mm": max([d for d in diffs if np.isfinite(d)], default=0.0),
        }
    return out


def print_summary(summary):
    for name, s in summary.items():
        print(f"== {name}: {s['designs']} designs, {s['cpu_s']:.1f} CPU s, statuses {s['by_status']}")
        print(f"   failed share of CPU time {100 * s['failed_share']:.1f} %, converged share "
              f"{100 * s['converged_share']:.1f} %; failed mean {s['failed_mean_cpu_s']:.2f} s / "
              f"{s['failed_mean_iterations']:.0f} it, converged mean {s['converged_mean_cpu_s']:.3f} s")
        print(f"   against the baseline: {len(s['status_changes'])} status changes {s['status_changes']}; "
              f"converged in both {s['converged_both']}, paths bitwise identical {s['paths_identical']}, "
              f"with other path points {s['paths_other_points']}, largest difference otherwise "
              f"{s['largest_path_difference_mm']:.3g} mm")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("mix")
    parser.add_argument("--variant", action="append", type=parse_variant, default=[])
    parser.add_argument("--sample", type=int, default=None, help="at most this many designs, evenly spaced")
    parser.add_argument("--stratified", nargs=2, type=int, metavar=("FAILED", "CONVERGED"),
                        help="this many designs recorded as failed and as converged, evenly spaced, "
                             "each weighted by its stratum's share of the mix")
    parser.add_argument("--json", help="write the rows and the summary here")
    args = parser.parse_args(argv)
    variants = args.variant or [("off", OFF), ("defaults", {})]
    mix = Mix.load(args.mix)
    mix = mix.with_designs(d for d in mix.designs if d.status != "infeasible")
    weights = None
    if args.stratified:
        mix, weights = stratified(mix, *args.stratified)
    else:
        mix = mix.subset(args.sample)
    rows = run(mix, variants)
    if weights is not None:
        for row, weight in zip(rows, weights):
            row["weight"] = weight
    summary = summarize(rows, [name for name, _ in variants])
    print_summary(summary)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"variants": variants, "summary": summary, "rows": rows}, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
