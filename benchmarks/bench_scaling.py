"""Scaling of the campaign service with the synthetic evaluator.

Three measurements (numbers go to docs/scaling.md; the store's checkpoint
cost is measured by ``benchmarks/bench_store.py``):

1. ``throughput``: evaluations per second of ``--serial`` and of
   ``mpirun -n 2`` (master evaluates in a thread beside a worker rank) for
   CPU-bound 0.1 s evaluations. The issue asks for -n 2 >= 1.8 x serial.
2. ``overhead``: the master's CPU time per evaluation at ``-n 2 ... 8``,
   master not evaluating, sleeping workers (so ranks can be oversubscribed on
   a small machine without the workers competing for cores). From it: the
   rank count at which one master saturates with 0.1 s evaluations,
   N_sat ~ 0.1 s / (master CPU per evaluation).
3. ``useful``: consumed (useful) vs discarded speculative evaluations of 4
   chains on 1-7 workers, with the speculation cap (``parallel.min_useful_share``
   0.8, the default) and without it (0).

Usage::

    python benchmarks/bench_scaling.py              # all three, a few minutes
    python benchmarks/bench_scaling.py throughput --evals 160
    python benchmarks/bench_scaling.py overhead --ranks 2 4 8
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TARGETS = ["kink1_mid_45.yaml", "kink1_late_60.yaml", "kink2_hook.yaml", "kink2_jog.yaml"]


def write_config(directory, name, chains, steps, cost, work, master_evaluates="auto", jitter=0.0, prefetch="auto",
                 min_useful_share=0.8):
    """A synthetic campaign of ``chains`` chains (targets x replicas) on the small scene."""
    import yaml

    targets = TARGETS[: min(chains, len(TARGETS))]
    data = {
        "version": 1, "name": name, "seed": 1, "evaluator": "synthetic",
        "output": os.path.join(directory, f"{name}.h5"),
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", "small.yaml")],
                   "targets": [os.path.join(ROOT, "configs", "targets", t) for t in targets],
                   "replicas": max(1, chains // len(targets))},
        "stopping": {"steps": steps},
        "synthetic": {"cost_s": cost, "jitter": jitter, "work": work},
        "parallel": {"master_evaluates": master_evaluates, "prefetch": prefetch,
                     "min_useful_share": min_useful_share},
        "store": {"checkpoint_interval_s": 30.0},
        "progress": {"mode": "quiet"},
    }
    path = os.path.join(directory, f"{name}.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh)
    return path, data["output"]


def run(cmd, timeout=1800):
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return time.perf_counter() - t0


def last_run(store):
    sys.path.insert(0, ROOT)
    from campaign.service.store import HDF5Store

    return HDF5Store(store).read().meta["runs"][-1]


def throughput(evals, cost=0.1, prefetch="auto"):
    """Serial vs mpirun -n 2, CPU-bound evaluations of ``cost`` seconds."""
    out = {}
    with tempfile.TemporaryDirectory() as d:
        chains = 4
        steps = max(2, evals // chains)
        cfg, store = write_config(d, "tp", chains, steps, cost, "spin", prefetch=prefetch)
        for label, cmd in (("serial", ["ccm-campaign", cfg, "--serial", "--overwrite"]),
                           ("mpi -n 2", ["mpirun", "-n", "2", "ccm-campaign", cfg, "--overwrite"])):
            wall = run(cmd)
            r = last_run(store)
            out[label] = {"evaluations": r["evaluations"], "run_s": r["wall_s"], "command_s": wall,
                          "evals_per_s": r["evaluations"] / r["wall_s"]}
    out["ratio"] = out["mpi -n 2"]["evals_per_s"] / out["serial"]["evals_per_s"]
    out["ratio_including_startup"] = out["serial"]["command_s"] / out["mpi -n 2"]["command_s"]
    return out


def overhead(ranks, cost=0.01, evals_per_worker=150):
    """Master CPU time per evaluation at each rank count (master not evaluating)."""
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in ranks:
            workers = n - 1
            chains = max(4, 2 * workers)
            steps = max(2, evals_per_worker * workers // chains)
            cfg, store = write_config(d, f"oh{n}", chains, steps, cost, "sleep", master_evaluates=False)
            run(["mpirun", "-n", str(n), "ccm-campaign", cfg, "--overwrite"])
            r = last_run(store)
            per_eval = r["master_cpu_s"] / r["evaluations"]
            ideal = workers / cost
            rows.append({
                "ranks": n, "workers": workers, "evaluations": r["evaluations"],
                "evals_per_s": r["evaluations"] / r["wall_s"], "ideal_evals_per_s": ideal,
                "efficiency": r["evaluations"] / r["wall_s"] / ideal,
                "master_cpu_per_eval_ms": 1e3 * per_eval,
                "saturation_ranks_at_0.1s": 1 + 0.1 / per_eval,
            })
    return rows


def useful(ranks, cost=0.02, chains=4, steps=60):
    """Useful (consumed) vs discarded evaluations with few chains, speculation capped and not.

    Sleeping workers, so that up to 8 ranks fit on a small machine; 4 chains,
    so that with more than 4 workers chains must speculate to keep them busy.
    """
    sys.path.insert(0, ROOT)
    from campaign.service.store import HDF5Store

    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in ranks:
            for share in (0.8, 0.0):  # capped (the default) and uncapped
                cfg, store = write_config(d, f"u{n}_{share}", chains, steps, cost, "sleep", master_evaluates=False,
                                          prefetch=1, min_useful_share=share)
                run(["mpirun", "-n", str(n), "ccm-campaign", cfg, "--overwrite"])
                state = HDF5Store(store).read()
                cols = state.evaluations.columns
                used = int(sum(cols["used"]))
                spent = sum(1 for det in cols["detail"] if not det)
                accepted = sum(int(sum(c.history["accepted"])) for c in state.chains)
                wall = state.meta["runs"][-1]["wall_s"]
                rows.append({"ranks": n, "workers": n - 1, "min_useful_share": share, "evaluations": spent,
                             "useful": used, "discarded": spent - used, "useful_share": used / spent,
                             "acceptance": accepted / sum(c.steps for c in state.chains),
                             "useful_per_s": used / wall, "evals_per_s": spent / wall})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", nargs="*", default=["throughput", "overhead", "useful"])
    p.add_argument("--evals", type=int, default=160, help="evaluations of the throughput runs")
    p.add_argument("--prefetch", type=lambda v: v if v == "auto" else int(v), default="auto",
                   help="parallel.prefetch of the throughput runs (auto or N)")
    p.add_argument("--ranks", type=int, nargs="+", default=[2, 3, 4, 5, 6, 8])
    p.add_argument("--json", action="store_true", help="print raw results as JSON")
    args = p.parse_args(argv)
    if shutil.which("mpirun") is None:
        sys.exit("mpirun not found (pip install mpich)")
    results = {}
    if "throughput" in args.what:
        results["throughput"] = throughput(args.evals, prefetch=args.prefetch)
        t = results["throughput"]
        print(f"throughput, 0.1 s CPU-bound evaluations: serial {t['serial']['evals_per_s']:.2f}/s, "
              f"-n 2 {t['mpi -n 2']['evals_per_s']:.2f}/s, ratio {t['ratio']:.2f} "
              f"(whole commands incl. startup: {t['ratio_including_startup']:.2f})", flush=True)
    if "overhead" in args.what:
        results["overhead"] = overhead(args.ranks)
        print("ranks  workers  evals/s  ideal  efficiency  master CPU/eval (ms)  saturation ranks @0.1 s")
        for r in results["overhead"]:
            print(f"{r['ranks']:5d}  {r['workers']:7d}  {r['evals_per_s']:7.1f}  {r['ideal_evals_per_s']:5.0f}  "
                  f"{r['efficiency']:10.2f}  {r['master_cpu_per_eval_ms']:20.3f}  {r['saturation_ranks_at_0.1s']:10.0f}",
                  flush=True)
    if "useful" in args.what:
        results["useful"] = useful(args.ranks)
        print("ranks  workers  cap   evaluations  useful  discarded  useful share  acceptance  useful/s  all/s")
        for r in results["useful"]:
            print(f"{r['ranks']:5d}  {r['workers']:7d}  {r['min_useful_share']:3.1f}  {r['evaluations']:11d}  "
                  f"{r['useful']:6d}  {r['discarded']:9d}  {r['useful_share']:12.2f}  {r['acceptance']:10.2f}  "
                  f"{r['useful_per_s']:8.1f}  {r['evals_per_s']:5.1f}", flush=True)
    if args.json:
        print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
