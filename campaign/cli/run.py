"""``ccm-campaign [run] CONFIG.yaml``: run or resume a design campaign.

Modes (all give identical stores, compare ``ccm-campaign report STORE --digest``):

* ``mpirun -n N ccm-campaign CONFIG.yaml``: rank 0 is the master, the other
  ranks evaluate; with two ranks the master evaluates too;
* ``ccm-campaign CONFIG.yaml --processes N``: the same on N spawned local processes;
* ``ccm-campaign CONFIG.yaml --serial`` (also plain runs outside ``mpirun``
  and ``mpirun -n 1``): everything in this process, ``mpi4py`` never imported;
* ``--executor futures`` with ``--processes N`` or under ``mpirun``: the same on
  ``concurrent.futures.ProcessPoolExecutor`` / ``mpi4py.futures.MPICommExecutor``;
* ``--executor dask`` (or ``parallel.backend: dask``): on a ``dask.distributed``
  cluster, started here (``--processes N`` workers) or named by ``parallel.dask_scheduler``.

Exit codes: 0 complete (or nothing to do), 1 internal error, 2 bad config or
usage, 3 interrupted by SIGTERM/SIGINT with a checkpoint written (resumable:
run again with ``--resume``), 4 stopped by the circuit breaker, 5 a worker
(MPI rank or process) died, hung or failed and could not be replaced, with a
checkpoint written (resumable).
"""

from __future__ import annotations

from campaign.service.transport import UrgentStop, pin_threads

# Before numpy/numba load anywhere: one compute thread per rank.
pin_threads()

import argparse  # noqa: E402
import contextlib  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from dataclasses import dataclass  # noqa: E402

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_BROKEN, EXIT_WORKER_LOST = 0, 1, 2, 3, 4, 5
#: Another run took the store's run lock over (--force-unlock): this run stopped without writing.
EXIT_LOCK_LOST = 6

#: Seconds the master waits for workers to stop after the run (a second
#: interrupt: none, the workers are killed or the MPI job aborted).
CLOSE_GRACE_S, URGENT_GRACE_S = 10.0, 0.5

#: Environment variables by which MPI launchers announce the job size.
#: (MPICH/Intel MPI hydra and PMI-2 srun, Open MPI, MVAPICH.) Job scripts pass
#: ``--mpi`` so that they do not depend on this list.
LAUNCHER_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE")


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign run", description="Run or resume a design campaign.")
    p.add_argument("config", help="campaign YAML file")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--serial", action="store_true", help="run everything in this process (no MPI)")
    mode.add_argument("--processes", type=int, metavar="N", help="evaluate on N local spawned processes")
    mode.add_argument("--mpi", action="store_true", help="use MPI even if no launcher was detected")
    p.add_argument("--executor", choices=("builtin", "futures", "dask"),
                   help="evaluation engine of --processes and MPI runs (default: the config's parallel.backend, "
                        "builtin): builtin (pipes / isend-Iprobe: a crashing candidate is quarantined, a hung "
                        "evaluation killed, silent ranks noticed), futures (the concurrent.futures contract: "
                        "ProcessPoolExecutor, mpi4py.futures.MPICommExecutor; docs/scaling.md) or dask (a "
                        "dask.distributed cluster, parallel.dask_scheduler; without MPI)")
    p.add_argument("--steps", type=int, metavar="N", help="override every chain's step budget")
    p.add_argument("--resume", action="store_true", help="continue the campaign in the store to its budgets")
    p.add_argument("--overwrite", action="store_true", help="replace an existing store")
    p.add_argument("--force-unlock", action="store_true",
                   help="take over the store's run lock even if its lease is live (only when that run is known "
                        "to be dead; a lapsed lease is taken over without it)")
    p.add_argument("--lock-wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for another run's run lock to be released or its lease to expire, "
                        "then take it over (resubmitted batch jobs); default 0: refuse at once")
    p.add_argument("--output", metavar="STORE", help="store path (default: the config's 'output')")
    p.add_argument("--progress", choices=("auto", "live", "log", "quiet"), help="override progress.mode")
    return p


def main(argv=None):
    """Entry point; returns the exit code.

    SIGINT/SIGTERM only set a flag from here on (:class:`StopFlag`), until the
    run is over: a signal during the preparation or the warm-up stops the run
    at its start (a checkpoint, exit 3), one during the shutdown changes nothing.
    The handlers before are put back last, when only the return is left.
    """
    stop = StopFlag()
    stop.install()
    try:
        return _main(argv, stop)
    finally:
        stop.restore()


def _main(argv, stop):
    args = build_parser().parse_args(argv)
    args.stop = stop
    if args.processes is not None and args.processes < 1:
        print("ccm-campaign: --processes: must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    if not args.lock_wait >= 0:
        print("ccm-campaign: --lock-wait: must be a number of seconds >= 0", file=sys.stderr)
        return EXIT_USAGE
    mpi = args.mpi or (not args.serial and args.processes is None and launcher_size() > 1)
    if args.executor == "futures" and args.processes is None and not mpi:
        print("ccm-campaign: --executor futures: needs --processes N or an MPI launch", file=sys.stderr)
        return EXIT_USAGE
    if args.executor == "dask" and mpi:
        print("ccm-campaign: --executor dask: runs without MPI (start it without mpirun)", file=sys.stderr)
        return EXIT_USAGE
    if mpi:
        return _main_mpi(args)
    return _main_local(args)


def engine(args, config):
    """The evaluation engine: ``--executor``, else the config's ``parallel.backend``."""
    return args.executor or config.data["parallel"]["backend"]


def launcher_size():
    """Job size announced by an MPI launcher (1 if none), read without importing MPI."""
    for name in LAUNCHER_SIZE_VARS:
        value = os.environ.get(name, "")
        if value.isdigit():
            return int(value)
    return 1


# -- preparation (rank 0 only) ----------------------------------------------
@dataclass
class Prepared:
    """A campaign ready to run: validated config, store, state and chains."""

    config: object
    store: object
    lock: object
    state: object
    drivers: list
    resumed: bool
    nothing_to_do: bool


def prepare(args):
    """Validate the config, check the store, build or restore the chains.

    Raises
    ------
    InputError, StoreError
        For anything the user has to fix; nothing has been written then.
    """
    from solver.inputs.errors import InputError

    from campaign.service.config import load_config
    from campaign.service.run_lock import lease_for
    from campaign.service.store import HDF5Store, RunLock

    if args.resume and args.overwrite:
        raise InputError("--resume", "cannot be combined with --overwrite")
    config = load_config(args.config)
    if args.steps is not None:
        config = config.with_steps(args.steps)
    if args.output:
        config = config.with_output(args.output)
    store = HDF5Store(config.output)
    lock = RunLock(store.path, force=args.force_unlock, wait_s=args.lock_wait,
                   lease_s=lease_for(config.data["store"]["checkpoint_interval_s"]))
    lock.acquire()
    store.fence = lock.check  # a run whose lock another run took over never writes again
    if lock.taken_from:
        owner = lock.taken_from
        print(f"ccm-campaign: --force-unlock: took over the run lock of pid {owner.get('pid')} on "
              f"{owner.get('host')}", file=sys.stderr)
    try:
        return _prepare_locked(config, store, lock, args)
    except BaseException:
        lock.release()
        raise


def _prepare_locked(config, store, lock, args):
    from solver.inputs.errors import InputError

    from campaign.service.scheduler import build_drivers
    from campaign.service.store import new_state, update_for_resume

    store.remove_stale_temporaries()
    resumed = store.exists() and not args.overwrite
    if resumed and not args.resume:
        raise InputError(
            "output", f"{store.path} already exists: add --resume to continue it or --overwrite to start over",
            config.source,
        )
    if resumed:
        state = store.read(resume=True)  # the head only: rows stay in the journal
        check_resumable(state, config)
        warn_on_version_change(state)
        warn_on_deadline_change(state, config)
        update_for_resume(state, config)
    else:
        state = new_state(config)
    drivers = build_drivers(config, state)
    nothing = resumed and state.status == "complete" and all(d.settled() for d in drivers)
    return Prepared(config, store, lock, state, drivers, resumed, nothing)


def warn_on_version_change(state):
    """Say so when the code or library versions differ from those of the store's last run."""
    from campaign.service.store import package_versions, version_changes

    changed = version_changes(state.meta.get("versions", {}), package_versions())
    if changed:
        print("ccm-campaign: warning: resuming with other versions than the store's last run ("
              + ", ".join(changed) + "); results may differ from an uninterrupted run", file=sys.stderr)


#: The operational keys that decide when an evaluation is cut off (the deadline and its clock);
#: a store made before ``deadline_clock`` existed measured on the wall clock.
DEADLINE_KEYS = {"deadline_s": None, "deadline_clock": "wall", "verify_deadline_s": 600.0, "kill_after_s": 900.0}


def warn_on_deadline_change(state, config):
    """Say so, in one line, when a resume cuts evaluations off otherwise than the store's last run.

    The deadline is an operational key, so a resume may change it; but an outcome it
    decides (a ``timeout`` or ``hung``) may then differ from what the uninterrupted run
    would have consumed.
    """
    import json

    before = json.loads(state.meta.get("config_json") or "{}").get("evaluation") or {}
    now = config.data["evaluation"]
    changed = [f"evaluation.{k}: {before.get(k, default)} -> {now[k]}" for k, default in DEADLINE_KEYS.items()
               if before.get(k, default) != now[k]]
    if changed:
        print("ccm-campaign: warning: resuming with another deadline than the store's last run ("
              + ", ".join(changed) + "); an outcome it decides may differ from an uninterrupted run", file=sys.stderr)


def check_resumable(state, config):
    """Refuse a resume whose physics (anything that shapes past steps) changed."""
    import json

    from solver.inputs.errors import InputError

    from campaign.service.config import physics_differences

    if state.meta.get("physics_sha256") == config.physics_sha256():
        return
    changed = physics_differences(json.loads(state.meta.get("physics_json", "{}")), config.physics())
    raise InputError(
        ", ".join(changed) or "physics",
        "changed since the store was started, so --resume would mix two campaigns; "
        "restore them, or use --overwrite or another --output",
        config.source,
    )


# -- local runs ---------------------------------------------------------------
def _main_local(args):
    from campaign.service.evaluator import build_evaluator
    from campaign.service.transport import ExecutorTransport, PoolTransport, SerialTransport, process_pool_executor

    prep = _prepare_or_report(args)
    if isinstance(prep, int):
        return prep
    config = prep.config
    deadline = config.data["evaluation"]["deadline_s"]
    try:
        evaluator = build_evaluator(config)
        evaluator.warm_up()  # in the master first, so the numba cache is written once
        kill_after = config.data["evaluation"]["kill_after_s"]
        if engine(args, config) == "dask":
            transport = _dask_transport(config, args, deadline, kill_after)
            if isinstance(transport, int):
                prep.lock.release()
                return transport
        elif args.processes is not None and engine(args, config) == "futures":
            transport = ExecutorTransport(process_pool_executor(config, args.processes, deadline), args.processes,
                                          prefetch(config, "processes"), kill_after, name="ProcessPoolExecutor",
                                          kind="processes")
        elif args.processes is not None:
            transport = PoolTransport(config, args.processes, deadline, prefetch(config, "processes"), kill_after)
        else:
            transport = SerialTransport(evaluator, deadline)
    except BaseException:
        prep.lock.release()
        raise
    return run_master(prep, transport, args)


def _prepare_or_report(args):
    """``prepare(args)``, or the exit code after printing why it failed."""
    from solver.inputs.errors import InputError

    from campaign.service.store import StoreError

    try:
        prep = prepare(args)
    except (InputError, StoreError) as err:
        print(f"ccm-campaign: {err}", file=sys.stderr)
        return EXIT_USAGE
    if prep.nothing_to_do:
        prep.lock.release()
        print(f"{prep.store.path}: campaign already complete ({len(prep.drivers)} chains at their budgets); "
              "nothing to do")
        return EXIT_OK
    return prep


def prefetch(config, transport):
    """Tasks per worker: ``parallel.prefetch``, where ``auto`` is 2 under MPI (a
    queued task hides the master's reply latency; measured in docs/scaling.md)
    and 1 for local processes (a queue hop is ~0.1 ms)."""
    value = config.data["parallel"]["prefetch"]
    if value == "auto":
        return 2 if transport == "mpi" else 1
    return value


def _dask_transport(config, args, deadline, kill_after):
    """The dask backend's transport, or exit code 2 after one line if dask is not installed."""
    try:
        from campaign.service.transport.dask_cluster import dask_transport
    except ImportError as err:
        print(f"ccm-campaign: parallel.backend: dask needs the optional extra ({err}); install it with "
              "pip install 'ccm-campaign[dask]'", file=sys.stderr)
        return EXIT_USAGE
    return dask_transport(config, args.processes, deadline, prefetch(config, "dask"), kill_after)


# -- MPI runs ----------------------------------------------------------------
def _main_mpi(args):
    from campaign.service.transport import mpi_comm

    comm = mpi_comm()
    if comm.Get_size() == 1:
        return _main_local(args)
    rank = comm.Get_rank()
    prep = payload = None
    try:
        if rank == 0:  # rank 0 alone reads and checks everything, then tells the others
            prep = _prepare_or_report(args)
            payload = ("exit", prep) if isinstance(prep, int) else ("run", prep.config)
        payload = comm.bcast(payload, root=0)
    except BaseException:  # an unexpected error before the broadcast would leave the workers waiting
        traceback.print_exc()
        comm.Abort(EXIT_ERROR)
    kind, value = payload
    if kind == "exit":
        return value if rank == 0 else EXIT_OK
    if engine(args, value) == "dask":  # every rank knows the config: all stop, rank 0 says why
        if rank == 0:
            prep.lock.release()
            print("ccm-campaign: parallel.backend: dask runs without MPI (start it without mpirun)", file=sys.stderr)
        return EXIT_USAGE
    if engine(args, value) == "futures":
        return _mpi_futures(comm, prep if rank == 0 else None, value, args)
    if rank == 0:
        return _mpi_master(comm, prep, args)
    return _mpi_worker(comm, value)


def _warm_up_in_turn(comm, evaluator, beat=None):
    """Rank 0 compiles (and writes the numba cache) first; the others then load it.

    ``beat``: this rank's heartbeat, whose lock the barrier holds (its MPI calls take
    turns with the beats under ``MPI_THREAD_SERIALIZED``).
    """
    if comm.Get_rank() == 0:
        evaluator.warm_up()
    with beat.lock if beat else contextlib.nullcontext():
        comm.Barrier()
    if comm.Get_rank() != 0:
        evaluator.warm_up()


def _mpi_worker(comm, config):
    from campaign.service.evaluator import build_evaluator
    from campaign.service.transport import ignore_stop_signals, mpi_worker, start_heartbeat

    ignore_stop_signals()
    beat = start_heartbeat(comm, config.data["parallel"]["heartbeat_timeout_s"])  # the warm-up may take long
    try:
        evaluator = build_evaluator(config)
        _warm_up_in_turn(comm, evaluator, beat)
    except BaseException:
        traceback.print_exc()
        comm.Abort(EXIT_ERROR)
    mpi_worker(comm, evaluator, config.data["evaluation"]["deadline_s"], beat)
    return EXIT_OK


def _mpi_master(comm, prep, args):
    from campaign.service.evaluator import build_evaluator
    from campaign.service.transport import MPITransport

    config = prep.config
    par = config.data["parallel"]
    master_evaluates = par["master_evaluates"]
    if master_evaluates == "auto":
        master_evaluates = comm.Get_size() == 2  # otherwise one of two cores would idle
    try:
        evaluator = build_evaluator(config)
        _warm_up_in_turn(comm, evaluator)
        transport = MPITransport(comm, evaluator, config.data["evaluation"]["deadline_s"], master_evaluates,
                                 prefetch(config, "mpi"), config.data["evaluation"]["kill_after_s"],
                                 par["heartbeat_timeout_s"])
        return run_master(prep, transport, args)
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(EXIT_ERROR)


def _mpi_futures(comm, prep, config, args):
    """Every rank: the campaign on ``mpi4py.futures.MPICommExecutor`` (rank 0 the master, the others serve)."""
    from mpi4py.futures import MPICommExecutor

    from campaign.service.evaluator import build_evaluator
    from campaign.service.transport import (ExecutorTransport, executor_initializer, heartbeat_watch,
                                            ignore_stop_signals, start_heartbeat)

    deadline = config.data["evaluation"]["deadline_s"]
    heartbeat_s = config.data["parallel"]["heartbeat_timeout_s"]
    beat = None
    try:
        if prep is None:
            ignore_stop_signals()
            beat = start_heartbeat(comm, heartbeat_s, executor=True)  # on COMM_WORLD, beside the executor's
        else:
            build_evaluator(config).warm_up()  # the numba cache is written once, before the workers load it
        comm.Barrier()
        with MPICommExecutor(comm, root=0, initializer=executor_initializer, initargs=(config, deadline)) as ex:
            if ex is None:
                if beat:
                    beat.stop()
                return EXIT_OK  # a worker: served until the master shut the executor down
            # MPI cannot replace a rank: a broken executor ends the run (max_fruitless=0), checkpointed
            transport = ExecutorTransport(lambda: ex, comm.Get_size() - 1, prefetch(config, "mpi"),
                                          config.data["evaluation"]["kill_after_s"], max_fruitless=0,
                                          name="MPICommExecutor", kind="mpi", comm=comm,
                                          watch=heartbeat_watch(comm, heartbeat_s))
            return run_master(prep, transport, args)
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(EXIT_ERROR)


# -- the master -----------------------------------------------------------------
class StopFlag:
    """Set by SIGTERM/SIGINT; only sets flags, so no state is ever torn by a signal.

    The scheduler polls it between results. A second SIGINT makes the stop
    urgent: if the scheduler is waiting for results (or evaluating in-process)
    it raises :class:`~campaign.service.transport.UrgentStop` there, where the
    state is consistent, and workers get no grace period to finish.
    """

    def __init__(self):
        self.reason = None
        self.urgent = False
        self.scheduler = None
        self.previous = {}

    def install(self, scheduler=None):
        """Take SIGTERM/SIGINT over (a no-op outside the main thread, where Python cannot)."""
        self.scheduler = scheduler
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGTERM, signal.SIGINT):
            self.previous[sig] = signal.signal(sig, self._handle)

    def restore(self):
        """Put the handlers found by :meth:`install` back."""
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        self.previous = {}

    def _handle(self, signum, frame):
        # Imports nothing: a signal may arrive in the middle of an import.
        if self.reason is not None and signum == signal.SIGINT:
            self.urgent = True
            if self.scheduler is not None and self.scheduler.waiting:
                raise UrgentStop(f"{self.reason}, then by a second SIGINT")
            return
        self.reason = self.reason or f"stopped by {signal.Signals(signum).name}"

    def __call__(self):
        return self.reason


def run_master(prep, transport, args):
    """Run the scheduler on ``transport``; checkpoint whatever happens."""
    from campaign.service.progress import make_progress
    from campaign.service.scheduler import Scheduler
    from campaign.service.store import LockLost
    from campaign.service.transport import mpi_abort

    config, state = prep.config, prep.state
    _note_run(state, transport, prep.resumed)
    prog = config.data["progress"]
    progress = make_progress(args.progress or prog["mode"], prog["log_interval_s"],
                             config.data["evaluation"]["deadline_s"])
    scheduler = Scheduler(prep.drivers, transport, state, prep.store, config.data["parallel"]["speculation"],
                          config.data["store"]["checkpoint_interval_s"], progress,
                          elapsed_before=float(state.meta.get("elapsed_s", 0.0)),
                          min_useful_share=config.data["parallel"]["min_useful_share"])
    stop = args.stop
    stop.scheduler = scheduler  # from now on a second SIGINT may end the wait for results at once
    clean, lost = False, None
    try:
        outcome = scheduler.run(stop)
    except LockLost as err:  # another run writes the store now: stop without a checkpoint
        lost = err
    except BaseException as err:
        _checkpoint_after_failure(scheduler, err)
        raise
    finally:
        # The stop handlers stay until main() returns: a further SIGINT/SIGTERM while the
        # workers close, the lock is released or the outcome is reported only sets the flag.
        stop.scheduler = None
        try:
            progress.close()
            clean = transport.close(URGENT_GRACE_S if stop.urgent else CLOSE_GRACE_S)
        finally:
            prep.lock.release()
    if lost is not None:
        print(f"ccm-campaign: {lost}", file=sys.stderr)
        code = EXIT_LOCK_LOST
    else:
        code = _report_outcome(outcome, scheduler, prep, _resume_command(prep, transport, args))
    if not clean and transport.kind == "mpi":
        # A worker is stuck in an evaluation past the grace period, or gone: the
        # checkpoint is written, so end the job now rather than wait in Finalize.
        print("ccm-campaign: a worker was lost or did not stop in time; aborting the MPI job", file=sys.stderr,
              flush=True)
        sys.stdout.flush()
        mpi_abort(code)
    return code


def _note_run(state, transport, resumed):
    from campaign.service.store import package_versions

    runs = state.meta.setdefault("runs", [])
    runs.append({"started": time.time(), "resumed": resumed, "host": os.uname().nodename,
                 "versions": package_versions(), **transport.describe()})


def _checkpoint_after_failure(scheduler, err):
    """Checkpoint status ``aborted`` after an unexpected error, if the state is consistent.

    An error in the middle of telling a result leaves the chains and the
    records disagreeing; then the last good checkpoint is kept as it is.
    """
    if not scheduler.consistent:
        print("ccm-campaign: the error interrupted a half-recorded result; the store keeps its last "
              "checkpoint", file=sys.stderr)
        return
    scheduler.message = f"aborted: {type(err).__name__}: {err}"
    try:
        scheduler.checkpoint("aborted")
    except Exception:  # noqa: BLE001 - the original error matters more
        traceback.print_exc()


def _resume_command(prep, transport, args):
    """The command that continues this campaign, as the user would type it."""
    launch = f"mpirun -n {transport.comm.Get_size()} " if transport.kind == "mpi" else ""
    mode = f" --processes {len(transport.workers)}" if transport.kind == "processes" else ""
    mode += f" --executor {args.executor}" if args.executor not in (None, "builtin") else ""
    output = f" --output {args.output}" if args.output else ""
    return f"{launch}ccm-campaign {prep.config.source}{mode}{output} --resume"


def _report_outcome(outcome, scheduler, prep, resume_command):
    from campaign.service.scheduler import BROKEN, COMPLETE, WORKER_LOST

    store = prep.store.path
    if outcome == COMPLETE:
        best = min((d for d in prep.drivers if math.isfinite(d.chain.best_objective)),
                   key=lambda d: d.chain.best_objective, default=None)
        best_text = (f"best objective {best.chain.best_objective:.6g} (chain {best.chain_id})"
                     if best else "no chain found a scored design")
        print(f"campaign complete: {len(prep.drivers)} chains, {best_text}.\n"
              f"Inspect it with:  ccm-campaign report {store}\n"
              f"Check it with:    ccm-campaign report {store} --digest")
        return EXIT_OK
    if outcome == BROKEN:
        print(f"ccm-campaign: {scheduler.message}\nThe store {store} holds everything up to now.", file=sys.stderr)
        return EXIT_BROKEN
    if outcome == WORKER_LOST:
        print(f"ccm-campaign: {scheduler.message}; checkpoint written to {store}.\n"
              f"Resume with:  {resume_command}", file=sys.stderr)
        return EXIT_WORKER_LOST
    print(f"ccm-campaign: {scheduler.message}; checkpoint written to {store}.\n"
          f"Resume with:  {resume_command}", file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
