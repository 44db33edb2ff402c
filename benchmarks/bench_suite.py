"""Synthesis on the target suite: does the search reach targets and scenes it was not tuned on?

For one half of the suite (``configs/targets/suite/index.yaml``, docs/synthesis.md
section 12), runs one campaign per scene with that scene's targets, ``--seeds``
replicas each, with the main job's settings (``configs/sweep.yaml``: objective,
mutation, rest rule, portfolio; ``--objective KEY=VALUE`` overrides objective keys),
under ``mpirun -n NP`` as a user would. Verification is off (``verify_subcell: 0``):
the measure is the search's own best design, as in the main job's path-error table.

Per target it reports the best design of each seed: H/L (largest distance over the
target length), whether every kink is turned within 15 deg and caused by a contact
(``kink_at_contact`` of :meth:`campaign.search.path_error.PathError.meets`), the
direction and length errors. A target is **reached** when a seed's best design has
H/L <= 0.15 and every kink within 15 deg at a contact; the suite's figures are the
share of targets reached (by any seed and per seed) and the median over targets of
the best seed's H/L.

Usage::

    python benchmarks/bench_suite.py --half held_out --steps 600 --seeds 3       # the issue's budget (hours)
    python benchmarks/bench_suite.py --half tuning --steps 150 --seeds 1 --objective lambda_turning=10
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUITE = os.path.join(ROOT, "configs", "targets", "suite")
#: A target is reached at this H/L with every kink within the bar's turn at a contact.
REACHED_H = 0.15


def suite_rows(half):
    """Index rows of the suite's targets in ``half`` (``all``: both)."""
    rows = yaml.safe_load(open(os.path.join(SUITE, "index.yaml")))["targets"]
    return [r for r in rows if half == "all" or r["half"] == half]


def campaign_config(scene, rows, seeds, steps, objective, out):
    """A campaign file for one scene's targets; returns its path."""
    sweep = yaml.safe_load(open(os.path.join(ROOT, "configs", "sweep.yaml")))
    evaluation = {**sweep.get("evaluation", {}), "verify_subcell": 0}
    data = {
        "version": 1, "name": f"suite-{scene}", "seed": sweep["seed"], "evaluator": "solver",
        "output": os.path.join(out, f"{scene}.h5"),
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", f"{scene}.yaml")],
                   "targets": [os.path.join(SUITE, r["file"]) for r in rows], "replicas": seeds},
        "stopping": {"steps": steps}, "mutation": sweep["mutation"],
        "objective": {**sweep.get("objective", {}), **objective}, "evaluation": evaluation,
        "progress": {"mode": "quiet"}, "store": {"checkpoint_interval_s": 60.0},
    }
    if sweep.get("portfolio"):
        data["portfolio"] = sweep["portfolio"]
    path = os.path.join(out, f"{scene}.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


def run_campaign(path, ranks):
    """Run one campaign under mpirun; returns its wall seconds."""
    t0 = time.perf_counter()
    cmd = ["mpirun", "-n", str(ranks), sys.executable, "-m", "campaign.cli", path, "--overwrite"]
    if ranks == 1:
        cmd = [sys.executable, "-m", "campaign.cli", path, "--overwrite"]
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def chain_rows(store_path, rows):
    """The best design's path error of every chain of a finished store."""
    from campaign.report.summary import ChainContext, best_path_error
    from campaign.service.store import HDF5Store

    state = HDF5Store(store_path).read()
    context = ChainContext(state)
    out = []
    for rec in state.chains:
        err = best_path_error(rec, context)
        kinks = [(k["target_turn"], k["traced_turn"], k["contact_onset"]) for k in err["kinks"]] if err else []
        out.append({"target": rows[rec.target]["name"], "family": rows[rec.target]["family"],
                    "replica": rec.replica, "h": err["hausdorff_rel"] if err else float("nan"),
                    "direction": err["direction_error"] if err else float("nan"),
                    "length": err["length_ratio"] if err else float("nan"),
                    "kinks": kinks, "meets": err["meets"] if err else {},
                    "statuses": {str(s): int(n) for s, n in zip(*np.unique(np.asarray(rec.history["status"]).astype(str),
                                                                           return_counts=True))}})
    return out


def reached(chain):
    return chain["h"] <= REACHED_H and bool(chain["meets"].get("kink_at_contact"))


def summary(chains):
    """Per-target lines and the suite's figures."""
    by_target = {}
    for c in chains:
        by_target.setdefault(c["target"], []).append(c)
    lines, best_h, any_reached, seed_rates = [], [], 0, []
    for name, cs in sorted(by_target.items()):
        best = min(cs, key=lambda c: (not reached(c), c["h"]))
        best_h.append(best["h"])
        any_reached += any(reached(c) for c in cs)
        seed_rates += [reached(c) for c in cs]
        kinks = "; ".join(f"{t:+.0f}→{'-' if tr != tr else f'{tr:+.0f}'}{' c' if on else ''}"
                          for t, tr, on in best["kinks"])
        lines.append(f"  {name:26s} H/L " + " ".join(f"{c['h']:.2f}" for c in cs)
                     + f"  best: dir {best['direction']:+.0f}°, length ×{best['length']:.2f}, kinks {kinks}"
                     + ("  REACHED" if reached(best) else ""))
    n = len(by_target)
    head = (f"{n} targets: reached (H/L <= {REACHED_H} and every kink within 15° at a contact) by any seed "
            f"{any_reached}/{n} = {100 * any_reached / max(n, 1):.0f} %, per seed {100 * np.mean(seed_rates):.0f} %; "
            f"median best-seed H/L {np.median(best_h):.3f}")
    return [head] + lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--half", default="held_out", choices=("tuning", "held_out", "all"))
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--np", type=int, default=2, help="MPI ranks (1: serial)")
    p.add_argument("--scenes", nargs="+", help="only these scenes")
    p.add_argument("--objective", nargs="*", default=[], metavar="KEY=VALUE",
                   help="objective keys over the main job's (YAML values)")
    p.add_argument("--out", default=os.path.join("/tmp", "bench_suite"))
    args = p.parse_args(argv)
    objective = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.objective)}
    os.makedirs(args.out, exist_ok=True)
    rows = suite_rows(args.half)
    chains, walls = [], {}
    for scene in sorted({r["scene"] for r in rows}):
        if args.scenes and scene not in args.scenes:
            continue
        mine = [r for r in rows if r["scene"] == scene]
        path = campaign_config(scene, mine, args.seeds, args.steps, objective, args.out)
        walls[scene] = run_campaign(path, args.np)
        chains += chain_rows(os.path.join(args.out, f"{scene}.h5"), mine)
        print(f"{scene}: {len(mine)} targets x {args.seeds} seeds x {args.steps} steps in {walls[scene]:.0f} s",
              flush=True)
    result = {"half": args.half, "steps": args.steps, "seeds": args.seeds, "objective": objective,
              "wall_s": walls, "chains": chains}
    from campaign.report.summary import jsonable

    with open(os.path.join(args.out, "suite.json"), "w") as fh:
        json.dump(jsonable(result), fh, indent=1)
    print("\n".join(summary(chains)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
