"""Synthesis benchmark: does a search mode reach the target path, and at what cost?

For every target in ``configs/targets/`` and several replicas, runs the campaign's
chains on the paper scene in two modes, serially in this process (the same
scheduler, chains and evaluator as ``ccm-campaign``, so the trajectories are
those of a campaign with the same settings):

* ``paper``: the paper's objective (``objective: {}``), the paper's rest rule
  (a disc meeting the material voids the design), no portfolio;
* ``defaults``: the ``objective``, ``evaluation.rest_overlap``, ``portfolio`` and
  ``mutation`` sections of ``configs/sweep.yaml`` (the user-facing defaults).

Per chain and consumed step it records the best objective, the designer's path
error of the best design so far (Hausdorff distance / target length,
:mod:`campaign.search.path_error`) and the CPU seconds spent in evaluations.
Writes ``synthesis.json`` and four figures into ``--out``:

* ``synthesis_steps.png``: per target, path error of the best design vs consumed
  steps (median and range over replicas), both modes;
* ``synthesis_cpu.png``: the same against CPU seconds;
* ``synthesis_objective.png``: best objective over its chain's initial objective;
* ``synthesis_anytime.png``: anytime performance, all targets and replicas pooled:
  path error vs CPU seconds, median and interquartile range.

Usage::

    python benchmarks/bench_synthesis.py                  # small budget, < 10 min on 2 loaded cores
    python benchmarks/bench_synthesis.py --full           # 300 steps x 3 replicas (hours)
    python benchmarks/bench_synthesis.py --steps 60 --replicas 2 --targets kink1_mid_45 kink1_late_60
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODES = ("paper", "defaults")


def mode_config(mode, targets, replicas, steps, directory):
    """The resolved campaign config of one mode (all targets, ``replicas`` each)."""
    import yaml

    from campaign.service.config import resolve

    sweep = yaml.safe_load(open(os.path.join(ROOT, "configs", "sweep.yaml")))
    data = {
        "version": 1, "name": f"bench-{mode}", "seed": sweep["seed"], "evaluator": "solver",
        "output": os.path.join(directory, f"{mode}.h5"),
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", "paper2016.yaml")],
                   "targets": [os.path.join(ROOT, "configs", "targets", f"{t}.yaml") for t in targets],
                   "replicas": replicas},
        "stopping": {"steps": steps},
        "mutation": sweep.get("mutation", "scaled"),
        "evaluation": {"deadline_s": sweep.get("evaluation", {}).get("deadline_s", 30.0)},
        "progress": {"mode": "quiet"},
        "store": {"checkpoint_interval_s": 86400.0},
    }
    if mode == "defaults":
        data["objective"] = sweep.get("objective", {})
        data["evaluation"]["rest_overlap"] = sweep.get("evaluation", {}).get("rest_overlap", "scene")
        if sweep.get("portfolio"):
            data["portfolio"] = sweep["portfolio"]
    path = os.path.join(directory, f"{mode}.yaml")
    text = yaml.safe_dump(data)
    with open(path, "w") as fh:
        fh.write(text)
    return resolve(data, path, text)


class CpuMeter:
    """Wraps an evaluator; remembers the CPU seconds of every chain step it evaluated."""

    def __init__(self, inner):
        self.inner, self.cpu = inner, {}

    def __call__(self, task, deadline_s):
        t0 = time.process_time()
        ev = self.inner(task, deadline_s)
        if not task.detail:
            self.cpu[(task.chain_id, task.step)] = self.cpu.get((task.chain_id, task.step), 0.0) + (
                time.process_time() - t0)
        return ev

    def warm_up(self):
        self.inner.warm_up()


def run_mode(config):
    """Run the campaign of ``config`` serially; returns (state, CpuMeter)."""
    from campaign.service.evaluator import build_evaluator
    from campaign.service.scheduler import Scheduler, build_drivers
    from campaign.service.store import MemoryStore, new_state
    from campaign.service.transport import SerialTransport

    state = new_state(config)
    meter = CpuMeter(build_evaluator(config))
    meter.warm_up()
    store = MemoryStore()
    sched = Scheduler(build_drivers(config, state), SerialTransport(meter, config.data["evaluation"]["deadline_s"]),
                      state, store, 1)
    sched.run()
    # A checkpoint moves the rows it writes out of the live state: read the whole
    # campaign back from the store, as `report` does.
    return store.read(), meter


def chain_curves(rec, target, cpu):
    """Per consumed step: best objective, path error of the best design so far, cumulative CPU s."""
    from campaign.search.path_error import path_error

    steps = rec.steps
    best = np.asarray(rec.history["best_objective"], dtype=float)
    error = np.full(steps, np.nan)
    entries = sorted(rec.accepted, key=lambda a: a["step"])
    current, value = None, np.inf
    j = 0
    for t in range(steps):
        while j < len(entries) and entries[j]["step"] <= t:
            if entries[j]["objective"] < value:
                value, current = entries[j]["objective"], entries[j]
            j += 1
        if current is not None:
            error[t] = path_error(np.asarray(current["path"]), target).hausdorff_rel
    seconds = np.cumsum([cpu.get((rec.chain_id, t), 0.0) for t in range(steps)])
    return {"best_objective": best.tolist(), "hausdorff_rel": error.tolist(), "cpu_s": seconds.tolist()}


def measure(targets, replicas, steps, directory):
    from campaign.report.summary import ChainContext, best_path_error

    results = {"targets": targets, "replicas": replicas, "steps": steps, "modes": {}}
    for mode in MODES:
        config = mode_config(mode, targets, replicas, steps, directory)
        t0 = time.perf_counter()
        state, meter = run_mode(config)
        wall = time.perf_counter() - t0
        context = ChainContext(state)
        chains = []
        statuses = {}
        for rec in state.chains:
            for s in rec.history["status"]:
                statuses[str(s)] = statuses.get(str(s), 0) + 1
            target = context.target(rec.target)
            chains.append({"chain": rec.chain_id, "target": targets[rec.target], "replica": rec.replica,
                           **chain_curves(rec, target, meter.cpu),
                           "final_path_error": best_path_error(rec, context)})
        results["modes"][mode] = {"wall_s": wall, "statuses": statuses, "chains": chains}
        print(f"{mode}: {len(chains)} chains x {steps} steps in {wall:.0f} s; statuses {statuses}", flush=True)
    return results


def _band(curves, grid=None, key="hausdorff_rel", x="steps"):
    """Median, min and max of curves over a common x grid (steps, or CPU seconds by interpolation)."""
    if x == "steps":
        y = np.array([c[key] for c in curves], dtype=float)
        return np.arange(y.shape[1]), np.nanmedian(y, 0), np.nanmin(y, 0), np.nanmax(y, 0), \
            np.nanpercentile(y, 25, 0), np.nanpercentile(y, 75, 0)
    ys = []
    for c in curves:
        t, v = np.asarray(c["cpu_s"]), np.asarray(c[key], dtype=float)
        ok = np.isfinite(v)
        if not ok.any():
            ys.append(np.full(len(grid), np.nan))
            continue
        # step function: the best so far at CPU time g is the last value reached before g
        idx = np.searchsorted(t, grid, side="right") - 1
        row = np.where(idx >= 0, v[np.clip(idx, 0, None)], np.nan)
        ys.append(row)
    y = np.array(ys)
    with np.errstate(all="ignore"):
        return (grid, np.nanmedian(y, 0), np.nanmin(y, 0), np.nanmax(y, 0), np.nanpercentile(y, 25, 0),
                np.nanpercentile(y, 75, 0))


def figures(results, out):
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    warnings.filterwarnings("ignore", category=RuntimeWarning)
    colours = {"paper": "tab:grey", "defaults": "tab:blue"}
    targets = results["targets"]
    written = []
    for x, name in (("steps", "synthesis_steps.png"), ("cpu", "synthesis_cpu.png"),
                    ("steps-objective", "synthesis_objective.png")):
        n = len(targets)
        cols = min(3, n)
        rows = (n + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), dpi=110, squeeze=False)
        for ax, target in zip(axes.flat, targets):
            for mode in MODES:
                curves = [c for c in results["modes"][mode]["chains"] if c["target"] == target]
                if x == "steps-objective":
                    for c in curves:
                        b = np.asarray(c["best_objective"], dtype=float)
                        c["relative_objective"] = (b / b[np.isfinite(b)][0]).tolist() if np.isfinite(b).any() else \
                            b.tolist()
                    g, med, lo, hi, _, _ = _band(curves, key="relative_objective")
                elif x == "cpu":
                    top = max(c["cpu_s"][-1] for m in MODES for c in results["modes"][m]["chains"]
                              if c["target"] == target)
                    g, med, lo, hi, _, _ = _band(curves, np.linspace(0, top, 200), x="cpu")
                else:
                    g, med, lo, hi, _, _ = _band(curves)
                ax.plot(g, med, color=colours[mode], label=f"{mode} (median)")
                ax.fill_between(g, lo, hi, color=colours[mode], alpha=0.2, lw=0)
            ax.set_title(target, fontsize=9)
            ax.set_xlabel("CPU seconds" if x == "cpu" else "consumed steps")
            ax.set_ylabel("best / initial objective" if x == "steps-objective" else "Hausdorff / target length")
            ax.grid(True, lw=0.3)
        for ax in list(axes.flat)[n:]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=8)
        fig.tight_layout()
        path = os.path.join(out, name)
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=110)
    for mode in MODES:
        curves = results["modes"][mode]["chains"]
        top = max(c["cpu_s"][-1] for m in MODES for c in results["modes"][m]["chains"])
        g, med, _, _, q1, q3 = _band(curves, np.linspace(0, top, 300), x="cpu")
        ax.plot(g, med, color=colours[mode], label=f"{mode}: median")
        ax.fill_between(g, q1, q3, color=colours[mode], alpha=0.25, lw=0, label=f"{mode}: interquartile range")
    ax.axhline(0.30, color="black", lw=0.8, ls=":", label="bar: 0.30")
    ax.set_xlabel("CPU seconds per chain")
    ax.set_ylabel("Hausdorff / target length of the best design")
    ax.set_title(f"anytime performance: {len(results['targets'])} targets x {results['replicas']} replicas", fontsize=9)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(out, "synthesis_anytime.png")
    fig.savefig(path)
    plt.close(fig)
    written.append(path)
    return written


def summary_lines(results):
    """Final path error per mode and target: median (min-max) over replicas."""
    lines = []
    for mode in MODES:
        m = results["modes"][mode]
        total = sum(m["statuses"].values())
        lines.append(f"{mode}: wall {m['wall_s']:.0f} s, infeasible {100 * m['statuses'].get('infeasible', 0) / total:.0f} %"
                     f" of {total} consumed steps")
        for target in results["targets"]:
            errs = [c["final_path_error"] for c in m["chains"] if c["target"] == target and c["final_path_error"]]
            h = sorted(e["hausdorff_rel"] for e in errs)
            if h:
                dirs = ", ".join(f"{e['direction_error']:+.0f}" for e in errs)
                lengths = ", ".join(f"{e['length_ratio']:.2f}" for e in errs)
                lines.append(f"  {target:26s} H/L median {np.median(h):.2f} ({h[0]:.2f}-{h[-1]:.2f}); "
                             f"direction {dirs} deg; length x {lengths}")
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=20, help="steps per chain (default 20)")
    p.add_argument("--replicas", type=int, default=2, help="replicas per target (default 2)")
    p.add_argument("--targets", nargs="+", help="target names (default: every file in configs/targets)")
    p.add_argument("--full", action="store_true", help="the full budget: 300 steps x 3 replicas")
    p.add_argument("--replot", action="store_true", help="only redraw the figures from --out/synthesis.json")
    p.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "bench_synthesis"),
                   help="directory for synthesis.json and the figures")
    args = p.parse_args(argv)
    if args.full:
        args.steps, args.replicas = 300, 3
    targets = args.targets or sorted(f[:-5] for f in os.listdir(os.path.join(ROOT, "configs", "targets"))
                                     if f.endswith(".yaml"))
    os.makedirs(args.out, exist_ok=True)
    sys.path.insert(0, ROOT)
    if args.replot:
        with open(os.path.join(args.out, "synthesis.json")) as fh:
            results = json.load(fh)
    else:
        results = measure(targets, args.replicas, args.steps, args.out)
        from campaign.report.summary import jsonable

        with open(os.path.join(args.out, "synthesis.json"), "w") as fh:
            json.dump(jsonable(results), fh)
    for path in figures(results, args.out):
        print("wrote", path)
    print("\n".join(summary_lines(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
