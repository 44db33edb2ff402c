"""Per-evaluation overhead of the transports: hand-rolled against the concurrent.futures engines.

The same synthetic campaign (4 chains, sleeping evaluations of ``--cost``
seconds, so that workers can be oversubscribed on a small machine) is run by
the scheduler on each transport, alternately (A B A B ...) so that the
machine's load affects both alike:

``local`` (``python benchmarks/bench_executors.py local``)
    :class:`PoolTransport` (spawned processes on pipes, the default of
    ``--processes``) against :class:`ExecutorTransport` on a spawn
    ``concurrent.futures.ProcessPoolExecutor``.
``mpi`` (``mpirun -n 3 python benchmarks/bench_executors.py mpi``)
    :class:`MPITransport` (raw ``isend``/``Iprobe``, the default under
    ``mpirun``; master not evaluating) against :class:`ExecutorTransport` on
    ``mpi4py.futures.MPICommExecutor`` over the same ranks.

Per run it prints the wall time per evaluation between the first and the
last result (start-up excluded), the overhead above the ideal
``cost / workers``, and the master's CPU time per evaluation.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def make_config(directory, steps, cost):
    import yaml

    from campaign.service.config import resolve

    data = {
        "version": 1, "name": "transport-bench", "seed": 3, "evaluator": "synthetic",
        "chains": {"scenes": [os.path.join(ROOT, "configs", "scenes", "small.yaml")],
                   "targets": [os.path.join(ROOT, "configs", "targets", "kink1_mid_45.yaml"),
                               os.path.join(ROOT, "configs", "targets", "kink2_hook.yaml")],
                   "replicas": 2},
        "stopping": {"steps": steps},
        "synthetic": {"cost_s": cost, "jitter": 0.0, "work": "sleep"},
        "store": {"checkpoint_interval_s": 1000.0},
        "output": os.path.join(directory, "bench.h5"),
    }
    text = yaml.safe_dump(data)
    path = os.path.join(directory, "bench.yaml")
    with open(path, "w") as fh:
        fh.write(text)
    return resolve(data, path, text)


def run(config, transport):
    """One campaign on ``transport``; returns (digest, evaluations, wall s per evaluation, master CPU s per eval)."""
    import numpy as np

    from campaign.service.digest import digest
    from campaign.service.scheduler import Scheduler, build_drivers
    from campaign.service.store import MemoryStore, new_state

    state, store = new_state(config), MemoryStore()
    cpu0 = time.process_time()
    Scheduler(build_drivers(config, state), transport, state, store, "auto", 1000.0).run(lambda: None)
    cpu = time.process_time() - cpu0
    transport.close(10.0)
    full = store.read()
    t_end = np.sort(np.asarray(full.evaluations.columns["t_end"]))
    n = len(t_end)
    return digest(full), n, (t_end[-1] - t_end[0]) / (n - 1), cpu / n


def show(label, result, cost, workers):
    _, n, per_eval, cpu = result
    print(f"{label:38s} {n:6d} evaluations  {1e3 * per_eval:7.3f} ms/eval  "
          f"overhead {1e3 * (per_eval - cost / workers):7.3f} ms  master CPU {1e3 * cpu:6.3f} ms/eval", flush=True)


def local(args):
    from campaign.service.transport import ExecutorTransport, PoolTransport, process_pool_executor

    with tempfile.TemporaryDirectory() as d:
        config = make_config(d, args.steps, args.cost)
        digests = set()
        for _ in range(args.rounds):
            for label, make in (
                ("PoolTransport (pipes)", lambda: PoolTransport(config, args.workers, None)),
                ("ExecutorTransport(ProcessPoolExecutor)",
                 lambda: ExecutorTransport(process_pool_executor(config, args.workers, None), args.workers,
                                           name="ProcessPoolExecutor")),
            ):
                transport = make()
                time.sleep(args.settle)  # let the workers import and warm up
                result = run(config, transport)
                digests.add(result[0])
                show(label, result, args.cost, args.workers)
        print(f"digests equal: {len(digests) == 1}")


def mpi(args):
    from mpi4py import MPI
    from mpi4py.futures import MPICommExecutor

    from campaign.service.evaluator import build_evaluator
    from campaign.service.transport import ExecutorTransport, MPITransport, executor_initializer, mpi_worker

    comm = MPI.COMM_WORLD
    rank, workers = comm.Get_rank(), comm.Get_size() - 1
    directory = comm.bcast(tempfile.mkdtemp() if rank == 0 else None)
    config = make_config(directory, args.steps, args.cost)
    evaluator = build_evaluator(config)
    evaluator.warm_up()
    digests = set()
    for _ in range(args.rounds):
        comm.Barrier()
        if rank == 0:
            result = run(config, MPITransport(comm, evaluator, None, False, 1, heartbeat_timeout_s=1e9))
            digests.add(result[0])
            show("MPITransport (isend/Iprobe)", result, args.cost, workers)
        else:
            mpi_worker(comm, evaluator, None)
        comm.Barrier()
        with MPICommExecutor(comm, root=0, initializer=executor_initializer, initargs=(config, None)) as ex:
            if ex is not None:
                result = run(config, ExecutorTransport(lambda: ex, workers, name="MPICommExecutor"))
                digests.add(result[0])
                show("ExecutorTransport(MPICommExecutor)", result, args.cost, workers)
    if rank == 0:
        print(f"digests equal: {len(digests) == 1}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["local", "mpi"])
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local run")
    p.add_argument("--steps", type=int, default=150, help="steps per chain (4 chains)")
    p.add_argument("--cost", type=float, default=0.005, help="seconds per evaluation (sleeping)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--settle", type=float, default=3.0, help="seconds for local workers to start")
    args = p.parse_args(argv)
    (local if args.what == "local" else mpi)(args)


if __name__ == "__main__":
    main()
