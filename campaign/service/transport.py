"""Where evaluations run: in-process, on a spawn pool, or on MPI ranks.

All three transports offer the same small interface to the scheduler:

``workers``
    ids of the evaluation slots (an MPI rank, a pool process, or 0 in-process);
``capacity``
    how many tasks each worker may hold at once (1 = no prefetch);
``send(worker, task)``
    hand a :class:`~campaign.service.evaluator.Task` to an idle worker;
``poll(timeout)``
    the ``(worker, Evaluation)`` pairs that finished, waiting at most
    ``timeout`` seconds for the first one;
``close(grace_s)``
    stop the workers; True if all of them acknowledged in time.

``mpi4py`` is imported only by :func:`mpi_comm`, so serial and pool runs never
initialise MPI. Under MPI, rank 0 is the master; with ``master_evaluates`` it
also evaluates in a thread so that ``-n 2`` keeps both cores busy (the master
loop itself sleeps between polls and needs little CPU).
"""

from __future__ import annotations

import os
import queue
import signal
import sys
import threading
import time
import traceback

#: MPI message tags of the master/worker protocol.
TAG_TASK, TAG_RESULT, TAG_STOP, TAG_BYE = 11, 12, 13, 14

#: Environment variables that pin numba and BLAS to one thread per rank.
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pin_threads():
    """One compute thread per process for numba and the BLAS libraries.

    Only effective before numpy and numba are imported, which is why
    :mod:`campaign.cli.run` calls it first thing (the console script imports
    nothing heavy before it); spawned pool workers inherit the environment.
    Overrides the user's values on purpose: more threads per rank would
    oversubscribe the cores and make parallel reductions run-to-run different.
    """
    for name in THREAD_VARS:
        os.environ[name] = "1"


def ignore_stop_signals():
    """Workers leave SIGINT/SIGTERM to the master, which checkpoints and stops them."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def run_task(evaluator, task, deadline_s, worker):
    """Evaluate one task and stamp the worker id (never raises)."""
    from campaign.service.evaluator import evaluate  # imported late: this module must not pull in numpy

    ev = evaluate(evaluator, task, deadline_s)
    ev.extra["worker"] = worker
    ev.extra["eval_id"] = task.eval_id
    return ev


class Backoff:
    """Exponential sleep between polls: fast after activity, cheap when idle."""

    def __init__(self, start=2e-5, cap=1e-3):
        self.start, self.cap, self.delay = start, cap, start

    def reset(self):
        self.delay = self.start

    def sleep(self, limit=None):
        delay = self.delay if limit is None else max(0.0, min(self.delay, limit))
        time.sleep(delay)
        self.delay = min(self.cap, self.delay * 2.0)


# -- in-process -------------------------------------------------------------
class SerialTransport:
    """One worker, the master itself: a task runs inside :meth:`poll`."""

    kind = "serial"
    capacity = 1

    def __init__(self, evaluator, deadline_s):
        self.evaluator, self.deadline_s = evaluator, deadline_s
        self.workers = [0]
        self._queue = []

    def send(self, worker, task):
        self._queue.append(task)

    def poll(self, timeout):
        if not self._queue:
            return []
        return [(0, run_task(self.evaluator, self._queue.pop(0), self.deadline_s, 0))]

    def close(self, grace_s=0.0):
        self._queue.clear()
        return True

    def describe(self):
        return {"transport": self.kind, "workers": 1}


class ThreadWorker:
    """An evaluation slot in a thread of the master process (MPI with few ranks)."""

    def __init__(self, evaluator, deadline_s, worker, results):
        self.worker, self.results = worker, results
        self.tasks = queue.Queue()
        self.thread = threading.Thread(
            target=self._loop, args=(evaluator, deadline_s), name=f"evaluator-{worker}", daemon=True
        )
        self.thread.start()

    def _loop(self, evaluator, deadline_s):
        while (task := self.tasks.get()) is not None:
            self.results.put((self.worker, run_task(evaluator, task, deadline_s, self.worker)))

    def send(self, task):
        self.tasks.put(task)

    def stop(self, grace_s):
        self.tasks.put(None)
        self.thread.join(grace_s)
        return not self.thread.is_alive()


# -- local process pool -----------------------------------------------------
class PoolTransport:
    """``n`` spawned worker processes, each with its own task queue.

    Spawn (not fork) keeps the workers free of the master's state and safe to
    use alongside MPI or threads. The master warms the solver first so that
    the numba cache is written once, before any worker starts.
    """

    kind = "processes"

    def __init__(self, config, n, deadline_s, capacity=1):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.capacity = capacity
        self.workers = list(range(1, n + 1))
        self.results = ctx.Queue()
        self.tasks = {w: ctx.Queue() for w in self.workers}
        self.procs = {
            w: ctx.Process(target=_pool_worker, args=(config, w, deadline_s, self.tasks[w], self.results),
                           name=f"ccm-worker-{w}", daemon=True)
            for w in self.workers
        }
        for proc in self.procs.values():
            proc.start()

    def send(self, worker, task):
        self.tasks[worker].put(task)

    def poll(self, timeout):
        out = []
        try:
            out.append(self.results.get(timeout=max(timeout, 1e-4)))
            while True:
                out.append(self.results.get_nowait())
        except queue.Empty:
            pass
        if not out:
            self._check_alive()
        return out

    def _check_alive(self):
        dead = [w for w, p in self.procs.items() if p.exitcode is not None]
        if dead:
            w = dead[0]
            raise RuntimeError(f"worker process {w} died (exit code {self.procs[w].exitcode})")

    def close(self, grace_s=10.0):
        for w in self.workers:
            if self.procs[w].exitcode is None:
                self.tasks[w].put(None)
        end = time.monotonic() + grace_s
        clean = True
        for proc in self.procs.values():
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                clean = False
        return clean

    def describe(self):
        return {"transport": self.kind, "workers": len(self.workers)}


def _pool_worker(config, worker, deadline_s, tasks, results):
    """Body of one pool process."""
    ignore_stop_signals()  # the master decides when to stop
    pin_threads()
    from campaign.service.evaluator import build_evaluator

    evaluator = build_evaluator(config)
    evaluator.warm_up()
    while (task := _next_pool_task(tasks)) is not None:
        results.put((worker, run_task(evaluator, task, deadline_s, worker)))


def _next_pool_task(tasks):
    """The next task, or None on STOP or once the master is gone (e.g. after kill -9)."""
    import multiprocessing as mp

    while True:
        try:
            return tasks.get(timeout=1.0)
        except queue.Empty:
            parent = mp.parent_process()
            if parent is not None and not parent.is_alive():
                return None


# -- MPI --------------------------------------------------------------------
def mpi_comm():
    """``MPI.COMM_WORLD``; the only place that imports ``mpi4py.MPI``."""
    from mpi4py import MPI

    return MPI.COMM_WORLD


def mpi_abort(code):
    """Abort every rank (no hang when the master fails); a no-op without MPI."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None:
        mpi.COMM_WORLD.Abort(code)


class MPITransport:
    """Master side of the MPI protocol (rank 0).

    Workers are ranks 1..size-1, plus rank 0 itself in a thread when
    ``master_evaluates``. Sends are non-blocking and polling uses
    ``Iprobe`` with an exponential backoff, so the master never blocks in a
    receive and never spins a core.
    """

    kind = "mpi"

    def __init__(self, comm, evaluator, deadline_s, master_evaluates, capacity=1):
        self.comm, self.capacity = comm, capacity
        self.remote = list(range(1, comm.Get_size()))
        self._local_results = queue.Queue()
        self.local = ThreadWorker(evaluator, deadline_s, 0, self._local_results) if master_evaluates else None
        if self.local:
            # The evaluating thread holds the GIL while it computes; hand it back to
            # the polling loop within 1 ms (default 5 ms) so remote workers get
            # their next task promptly.
            sys.setswitchinterval(1e-3)
        self.workers = ([0] if self.local else []) + self.remote
        self._sends = []
        self._backoff = Backoff()

    def send(self, worker, task):
        if worker == 0:
            self.local.send(task)
            return
        self._sends = [r for r in self._sends if not r.Test()]
        self._sends.append(self.comm.isend(task, dest=worker, tag=TAG_TASK))

    def poll(self, timeout):
        from mpi4py import MPI

        end = time.monotonic() + timeout
        status = MPI.Status()
        while True:
            out = []
            while True:
                try:
                    out.append(self._local_results.get_nowait())
                except queue.Empty:
                    break
            while self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_RESULT, status=status):
                source = status.Get_source()
                out.append((source, self.comm.recv(source=source, tag=TAG_RESULT)))
            if out:
                self._backoff.reset()
                return out
            left = end - time.monotonic()
            if left <= 0:
                return []
            self._backoff.sleep(left)

    def close(self, grace_s=10.0):
        """Tell every worker to stop and wait for its goodbye (late results are dropped)."""
        from mpi4py import MPI

        for rank in self.remote:
            self._sends.append(self.comm.isend(None, dest=rank, tag=TAG_STOP))
        clean = self.local.stop(grace_s) if self.local else True
        waiting, end = set(self.remote), time.monotonic() + grace_s
        status, backoff = MPI.Status(), Backoff()
        while waiting and time.monotonic() < end:
            if self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
                self.comm.recv(source=status.Get_source(), tag=status.Get_tag())
                if status.Get_tag() == TAG_BYE:
                    waiting.discard(status.Get_source())
                backoff.reset()
            else:
                backoff.sleep()
        if not waiting:  # every worker has received its STOP, so the sends are complete
            MPI.Request.Waitall(self._sends)
        return clean and not waiting

    def describe(self):
        from mpi4py import MPI

        return {
            "transport": self.kind,
            "workers": len(self.workers),
            "mpi_size": self.comm.Get_size(),
            "master_evaluates": self.local is not None,
            "mpi_library": MPI.Get_library_version().strip().splitlines()[0],
        }


def mpi_worker(comm, evaluator, deadline_s):
    """Worker rank loop: evaluate tasks from rank 0 until told to stop.

    Evaluation errors come back as statuses (see :func:`run_task`); anything
    else that goes wrong here is a bug, reported and turned into an Abort so
    that no rank is left waiting.
    """
    from mpi4py import MPI

    rank, status, backoff = comm.Get_rank(), MPI.Status(), Backoff()
    try:
        while True:
            if not comm.Iprobe(source=0, tag=MPI.ANY_TAG, status=status):
                backoff.sleep()
                continue
            backoff.reset()
            message = comm.recv(source=0, tag=status.Get_tag())
            if status.Get_tag() == TAG_STOP:
                comm.send(None, dest=0, tag=TAG_BYE)
                return
            comm.send(run_task(evaluator, message, deadline_s, rank), dest=0, tag=TAG_RESULT)
    except Exception:  # noqa: BLE001 - report, then take the job down instead of hanging
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(1)
