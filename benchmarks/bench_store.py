"""Cost of a checkpoint and the master's memory as the store grows (numbers go to docs/scaling.md).

Two measurements:

``campaign``
    A real synthetic campaign in this process: the scheduler, hill-climber
    chains and the synthetic evaluator (``cost_s: 0``, so the master's own
    work is all there is), checkpointing an :class:`HDF5Store` every
    ``--interval`` seconds until ``--evaluations`` are logged. Prints, per
    checkpoint, the rows logged so far, the rows that checkpoint appended
    and its time; at the end the peak resident memory of the process (the
    master) and the time to read the whole store back (``report``).
``append``
    The store alone, fed as a fast master would feed it: checkpoints of
    ``--batch`` evaluation rows with their chains' history rows (objective
    terms, current and best terms, counts) and an accepted design (80 masks,
    a 21-point path) every 20 steps, up to ``--evaluations`` rows. It reaches
    a million rows in a minute or two where the campaign needs 15-20 minutes
    of master time on this machine.

Usage::

    python benchmarks/bench_store.py campaign --evaluations 200000
    python benchmarks/bench_store.py append --evaluations 1000000
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from campaign.service.store import HDF5Store  # noqa: E402

MARKS = (10_000, 100_000, 500_000, 1_000_000)


class TimedStore(HDF5Store):
    """An :class:`HDF5Store` that notes rows, appended rows and seconds of every write."""

    def __init__(self, path):
        super().__init__(path)
        self.writes = []

    def write(self, state):
        before = len(state.evaluations) - len(state.evaluations.columns["eval_id"])
        super().write(state)
        rows = len(state.evaluations)
        self.writes.append({"rows": rows, "appended": rows - before, "write_s": self.last_write_s,
                            "rss_mb": rss_mb()})


def rss_mb():
    """Resident memory of this process now (MB; Linux)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def campaign(directory, evaluations, chains, interval):
    """Run a synthetic campaign of about ``evaluations`` evaluations; returns (store, wall s)."""
    import yaml

    from campaign.service.config import resolve
    from campaign.service.evaluator import SyntheticEvaluator
    from campaign.service.scheduler import Scheduler, build_drivers
    from campaign.service.store import new_state
    from campaign.service.transport import SerialTransport

    data = {
        "version": 1, "name": "store-bench", "seed": 1, "evaluator": "synthetic",
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", "small.yaml")],
                   "targets": [os.path.join(ROOT, "configs", "targets", "kink1_mid_45.yaml")],
                   "replicas": chains},
        "stopping": {"steps": max(2, evaluations // chains)},
        "synthetic": {"cost_s": 0.0, "fault": "raise", "fault_fraction": 0.05},
        "store": {"checkpoint_interval_s": interval},
        "output": os.path.join(directory, "campaign.h5"),
    }
    text = yaml.safe_dump(data)
    path = os.path.join(directory, "campaign.yaml")
    with open(path, "w") as fh:
        fh.write(text)
    config = resolve(data, path, text)
    state = new_state(config)
    store = TimedStore(config.output)
    evaluator = SyntheticEvaluator.from_config(config.data["synthetic"])
    scheduler = Scheduler(build_drivers(config, state), SerialTransport(evaluator, None), state, store,
                          "auto", interval)
    t0 = time.perf_counter()
    scheduler.run(lambda: None)
    return store, time.perf_counter() - t0


def append(directory, evaluations, batch, chains=8, terms=6):
    """Checkpoints of ``batch`` rows through the store until ``evaluations`` rows; returns the store."""
    import numpy as np

    from campaign.service.scheduler import _append_row
    from campaign.service.store import CampaignState, ChainRecord

    store = TimedStore(os.path.join(directory, "append.h5"))
    state = CampaignState({"status": "running"}, {"scenes": [], "targets": [], "files": {}}, [])
    for c in range(chains):
        rec = ChainRecord(c, 0, 0, c, evaluations // chains)
        rec.state = {"step": 0, "current_masks": np.ones((80, 5))}
        state.chains.append(rec)
    names = [f"t{k}" for k in range(terms)]
    eval_id = 0
    while eval_id < evaluations:
        for i in range(batch):
            rec = state.chains[eval_id % chains]
            step = rec.steps
            row = {"step": step, "status": "converged", "objective": 1.0 / (step + 1), "accepted": step % 20 == 0,
                   "current_objective": 1.0, "best_objective": 1.0, "epoch": 0, "wall_time": float(eval_id),
                   **{f"{kind}.{n}": 0.1 for kind in ("terms", "current", "best") for n in names},
                   "n_converged": step + 1}
            _append_row(rec.history, row)
            if step % 20 == 0:
                rec.accepted.append({"step": step, "objective": 1.0, "load": 1.0, "masks": np.ones((80, 5)),
                                     "path": np.ones((21, 2))})
            state.evaluations.append(eval_id=eval_id, chain=rec.chain_id, step=step, status="converged",
                                     objective=1.0, used=True, detail=False, worker=1 + eval_id % 1000,
                                     t_submit=0.0, t_start=0.0, t_end=0.0, message="")
            eval_id += 1
        for rec in state.chains:
            rec.state = {**rec.state, "step": rec.steps}
        store.write(state)
    return store


def report(store, wall_s=None):
    print("rows logged   appended   checkpoint (s)   RSS (MB)")
    shown = set()
    for w in store.writes:
        mark = next((m for m in MARKS if w["rows"] >= m and m not in shown), None)
        if mark is not None or w is store.writes[-1]:
            shown.add(mark)
            print(f"{w['rows']:11,d}  {w['appended']:9,d}  {w['write_s']:15.3f}  {w['rss_mb']:9.0f}")
    times = [w["write_s"] for w in store.writes]
    per_row = [w["write_s"] / w["appended"] * 1e6 for w in store.writes if w["appended"] > 0]
    print(f"{len(times)} checkpoints: median {sorted(times)[len(times) // 2]:.3f} s, max {max(times):.3f} s; "
          f"median {sorted(per_row)[len(per_row) // 2]:.1f} us per appended row")
    if wall_s is not None:
        print(f"campaign wall time {wall_s:.0f} s, {store.writes[-1]['rows'] / wall_s:.0f} evaluations/s")
    print(f"peak RSS of this process (the master): {peak_rss_mb():.0f} MB")
    sizes = [os.path.getsize(p) / 1e6 for p in (store.path, store.journal_path)]
    t0 = time.perf_counter()
    state = HDF5Store(store.path).read()
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    HDF5Store(store.path).read(resume=True)
    head_s = time.perf_counter() - t0
    print(f"head {sizes[0]:.2f} MB, journal {sizes[1]:.0f} MB; full read (report) {read_s:.1f} s "
          f"({len(state.evaluations):,d} rows), head read (resume) {head_s:.3f} s")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["campaign", "append"])
    p.add_argument("--evaluations", type=int, default=None,
                   help="rows to log (default: 200,000 for campaign, 1,000,000 for append)")
    p.add_argument("--chains", type=int, default=4, help="chains of the campaign")
    p.add_argument("--interval", type=float, default=5.0, help="checkpoint interval of the campaign (s)")
    p.add_argument("--batch", type=int, default=5000, help="rows per checkpoint of append")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        if args.what == "campaign":
            store, wall = campaign(d, args.evaluations or 200_000, args.chains, args.interval)
            report(store, wall)
        else:
            report(append(d, args.evaluations or 1_000_000, args.batch))


if __name__ == "__main__":
    main()
