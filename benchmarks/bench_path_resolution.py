"""Cost of resolving the traced path (``fidelity.turn_tol``) on the designs a campaign evaluates.

Every design a campaign store's chains accepted (the hill climbers' trajectories: the
mix of designs a campaign really analyses) is analysed at the campaign's fidelity
with each turn tolerance, the tolerances interleaved design by design so that the
load of a shared machine affects them alike. Prints, per tolerance, the converged
count, the CPU seconds per analysis (median, p90, total), the median number of
levels and Newton iterations, and the total time relative to the first tolerance
(docs/accuracy.md quotes it).

Usage::

    python benchmarks/bench_path_resolution.py STORE [--turn 0,10,5,2.5] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def accepted_designs(store_path):
    """(scene, [Design]) of every chain of the store, chain by chain."""
    from solver import Design

    from campaign.report.summary import ChainContext
    from campaign.service.store import HDF5Store

    state = HDF5Store(store_path).read()
    context = ChainContext(state)
    out = []
    for rec in state.chains:
        designs = [Design(np.asarray(a["masks"], dtype=float), float(a["load"])) for a in rec.accepted]
        out.append((context.scene(rec.scene), designs))
    return out


def measure(store_path, turns):
    from solver import analyze

    rows = {t: {"cpu": [], "levels": [], "newton": [], "converged": 0} for t in turns}
    for scene, designs in accepted_designs(store_path):
        scenes = {t: scene.with_changes(fidelity={"turn_tol": t}) for t in turns}
        for design in designs:
            for t in turns:
                cpu = time.process_time()
                result = analyze(scenes[t], design, deadline=600.0)
                rows[t]["cpu"].append(time.process_time() - cpu)
                rows[t]["levels"].append(len(result.load_factors))
                rows[t]["newton"].append(result.newton_iterations)
                rows[t]["converged"] += int(result.ok)
    base = sum(rows[turns[0]]["cpu"])
    return [{"turn_tol": t, "designs": len(r["cpu"]), "converged": r["converged"],
             "median_s": float(np.median(r["cpu"])), "p90_s": float(np.percentile(r["cpu"], 90)),
             "total_s": float(sum(r["cpu"])), "relative_total": float(sum(r["cpu"]) / base) if base else None,
             "median_levels": float(np.median(r["levels"])), "median_newton": float(np.median(r["newton"]))}
            for t, r in rows.items()]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("store", help="campaign store (HDF5)")
    parser.add_argument("--turn", default="0,10,5,2.5", help="turn tolerances (deg), the first is the baseline")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = measure(args.store, [float(v) for v in args.turn.split(",")])
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| turn_tol | designs | converged | median s | p90 s | total s | vs first | levels | Newton it |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['turn_tol']:g} | {r['designs']} | {r['converged']} | {r['median_s']:.3f} | {r['p90_s']:.3f} | "
              f"{r['total_s']:.1f} | {r['relative_total']:.2f} | {r['median_levels']:.0f} | {r['median_newton']:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
