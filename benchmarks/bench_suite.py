"""Synthesis on the target suite: does the search reach targets and scenes it was not tuned on?

For one half of the suite (``configs/targets/suite/index.yaml``, docs/synthesis.md
section 12), runs one campaign per scene with that scene's targets, ``--seeds``
replicas each, under ``mpirun -n NP`` as a user would, in one of two modes:

* ``defaults``: the main job's settings (``configs/sweep.yaml``: objective, mutation,
  rest rule, portfolio; ``--objective KEY=VALUE`` overrides objective keys);
* ``paper``: the paper's objective, the paper's own mutation (``mode: paper``,
  p = 0.08, m_max = 6: configs/paper2016-example1.yaml), the scene's rest rule, no
  portfolio.

Verification is off (``verify_subcell: 0``): the measure is the search's own best
design, as in the main job's path-error table.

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
    python benchmarks/bench_suite.py --plot /tmp/bench_suite /tmp/bench_suite_paper --out docs/images

Each run writes ``suite.json`` (per chain: the best design's path error and its curve
against evaluation seconds, :func:`campaign.report.summary.best_path_error_curve`);
``--plot DIR...`` draws the anytime curves of several runs (median and interquartile
range of the best H/L and of the largest kink-turn error over the chains) into
``suite_anytime.png``.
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


#: The paper's own mutation (configs/paper2016-example1.yaml).
PAPER_MUTATION = {"mode": "paper", "probability": 0.08, "m_max": 6.0}


def campaign_config(scene, rows, seeds, steps, objective, out, mode="defaults", overrides=None):
    """A campaign file for one scene's targets; returns its path.

    ``overrides`` maps a section (``mutation``, ``portfolio``, ``evaluation``) to keys
    set over the mode's."""
    sweep = yaml.safe_load(open(os.path.join(ROOT, "configs", "sweep.yaml")))
    evaluation = {"deadline_s": sweep["evaluation"]["deadline_s"], "verify_subcell": 0}
    if mode == "defaults":
        evaluation.update(sweep["evaluation"], verify_subcell=0)
    data = {
        "version": 1, "name": f"suite-{scene}", "seed": sweep["seed"], "evaluator": "solver",
        "output": os.path.join(out, f"{scene}.h5"),
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", f"{scene}.yaml")],
                   "targets": [os.path.join(SUITE, r["file"]) for r in rows], "replicas": seeds},
        "stopping": {"steps": steps},
        "mutation": sweep["mutation"] if mode == "defaults" else PAPER_MUTATION,
        "objective": {**sweep.get("objective", {}), **objective} if mode == "defaults" else {**objective},
        "evaluation": evaluation,
        "progress": {"mode": "quiet"}, "store": {"checkpoint_interval_s": 60.0},
    }
    if sweep.get("portfolio") and mode == "defaults":
        data["portfolio"] = sweep["portfolio"]
    for section, keys in (overrides or {}).items():
        base = data.get(section) or {}
        data[section] = {**({"mode": base} if isinstance(base, str) else base), **keys}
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
    from campaign.report.summary import ChainContext, best_path_error, best_path_error_curve
    from campaign.service.store import HDF5Store

    state = HDF5Store(store_path).read()
    context = ChainContext(state)
    cols = state.evaluations.columns
    out = []
    for rec in state.chains:
        err = best_path_error(rec, context)
        kinks = [(k["target_turn"], k["traced_turn"], k["contact_onset"]) for k in err["kinks"]] if err else []
        out.append({"target": rows[rec.target]["name"], "family": rows[rec.target]["family"],
                    "replica": rec.replica, "h": err["hausdorff_rel"] if err else float("nan"),
                    "direction": err["direction_error"] if err else float("nan"),
                    "length": err["length_ratio"] if err else float("nan"),
                    "kinks": kinks, "meets": err["meets"] if err else {},
                    "curve": best_path_error_curve(rec, context, cols),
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


def anytime_figure(directories, out):
    """Median and interquartile range over chains of the best H/L and the largest kink-turn
    error against evaluation seconds, one colour per run; returns the PNG's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), dpi=110)
    for colour, directory in zip(("tab:blue", "tab:grey", "tab:orange", "tab:green"), directories):
        run = json.load(open(os.path.join(directory, "suite.json")))
        top = max((c["curve"][-1]["seconds"] for c in run["chains"] if c["curve"]), default=1.0)
        grid = np.linspace(0.0, top, 200)
        changes = {**(run["objective"] or {}), **{f"{sec}.{k}": v for sec, keys in (run.get("overrides") or {}).items()
                                                  for k, v in keys.items()}}
        label = f"{run.get('mode', 'defaults')}, {run['half']}" + "".join(f", {k} {v}" for k, v in changes.items())
        for ax, key in zip(axes, ("hausdorff_rel", "turn_error")):
            ys = np.array([_step_curve(c["curve"], key, grid) for c in run["chains"]])
            with np.errstate(all="ignore"):
                ax.plot(grid, np.nanmedian(ys, 0), color=colour, label=label)
                ax.fill_between(grid, np.nanpercentile(ys, 25, 0), np.nanpercentile(ys, 75, 0), color=colour,
                                alpha=0.2, lw=0)
    for ax, name in zip(axes, ("best H/L", "largest |kink turn error| of the best (deg)")):
        ax.set_xlabel("evaluation seconds per chain")
        ax.set_ylabel(name)
        ax.grid(True, lw=0.3)
    axes[0].axhline(REACHED_H, color="black", lw=0.8, ls=":")
    axes[1].axhline(15.0, color="black", lw=0.8, ls=":")
    for ax in axes:
        ax.set_ylim(bottom=0.0)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", fontsize=7, ncol=1, frameon=False)
    fig.tight_layout(rect=(0, 0.06 * len(labels) + 0.02, 1, 1))
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "suite_anytime.png")
    fig.savefig(path)
    plt.close(fig)
    return path


def _step_curve(curve, key, grid):
    """The best-so-far value at each grid time (NaN before the first scored design)."""
    if not curve:
        return np.full(len(grid), np.nan)
    t = np.array([p["seconds"] for p in curve])
    v = np.array([p[key] for p in curve], dtype=float)
    idx = np.searchsorted(t, grid, side="right") - 1
    return np.where(idx >= 0, v[np.clip(idx, 0, None)], np.nan)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--half", default="held_out", choices=("tuning", "held_out", "all"))
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--np", type=int, default=2, help="MPI ranks (1: serial)")
    p.add_argument("--scenes", nargs="+", help="only these scenes")
    p.add_argument("--objective", nargs="*", default=[], metavar="KEY=VALUE",
                   help="objective keys over the main job's (YAML values)")
    p.add_argument("--mode", default="defaults", choices=("defaults", "paper"))
    p.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                   help="other keys over the mode's, e.g. portfolio.min_gap=0.25 mutation.adapt_window=20")
    p.add_argument("--plot", nargs="+", metavar="DIR", help="only draw the anytime curves of these runs into --out")
    p.add_argument("--out", default=os.path.join("/tmp", "bench_suite"))
    args = p.parse_args(argv)
    if args.plot:
        print("wrote", anytime_figure(args.plot, args.out))
        return 0
    objective = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.objective)}
    overrides = {}
    for item in args.set:
        dotted, value = item.split("=", 1)
        section, key = dotted.split(".", 1)
        overrides.setdefault(section, {})[key] = yaml.safe_load(value)
    os.makedirs(args.out, exist_ok=True)
    rows = suite_rows(args.half)
    chains, walls = [], {}
    for scene in sorted({r["scene"] for r in rows}):
        if args.scenes and scene not in args.scenes:
            continue
        mine = [r for r in rows if r["scene"] == scene]
        path = campaign_config(scene, mine, args.seeds, args.steps, objective, args.out, args.mode, overrides)
        walls[scene] = run_campaign(path, args.np)
        chains += chain_rows(os.path.join(args.out, f"{scene}.h5"), mine)
        print(f"{scene}: {len(mine)} targets x {args.seeds} seeds x {args.steps} steps in {walls[scene]:.0f} s",
              flush=True)
    result = {"half": args.half, "mode": args.mode, "steps": args.steps, "seeds": args.seeds, "objective": objective,
              "overrides": overrides,
              "wall_s": walls, "chains": chains}
    from campaign.report.summary import jsonable

    with open(os.path.join(args.out, "suite.json"), "w") as fh:
        json.dump(jsonable(result), fh, indent=1)
    print("\n".join(summary(chains)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
