"""The transport interface on any ``concurrent.futures.Executor``: a spawn
``ProcessPoolExecutor``, ``mpi4py.futures.MPICommExecutor``, or a ``dask.distributed``
client's executor (:mod:`campaign.service.transport.dask_cluster`)."""

from __future__ import annotations

import sys
import time

from campaign.service.transport.base import (BookedTransport, WorkerBook, ignore_stop_signals, pin_threads,
                                            run_task, stop_signals_blocked)


class ExecutorTransport(BookedTransport):
    """The transport interface on the standard ``concurrent.futures.Executor`` contract.

    ``send`` submits :func:`executor_task` and keeps the future; ``poll``
    waits for the first futures to finish (``concurrent.futures.wait``) and
    returns their outcomes in completion order; ``close`` cancels what has not
    started and shuts the executor down. The scheduler on top keeps the
    deterministic consumption order, so any engine that implements the
    contract gives the same campaign: ``ProcessPoolExecutor`` locally,
    ``mpi4py.futures.MPICommExecutor``/``MPIPoolExecutor`` under MPI.

    Workers are ``n`` slots of one task each (``capacity`` with prefetch),
    numbered 1..n; the executor decides which process runs a task. What the
    contract does not say, this class cannot know: which process a task runs
    on, when it started, or which task a dying process was running. So

    * a task whose future fails because the executor broke (a worker process
      died: ``BrokenExecutor``) comes back as ``lost`` and is sent again on a
      new executor; once one candidate was in flight at more than
      ``max_fruitless`` breaks the transport gives up (:attr:`lost`), so a
      candidate that kills its worker ends the run with a checkpoint (exit 5)
      instead of being quarantined as ``crashed`` as :class:`PoolTransport`
      does (which task killed the process is not known);
    * a future that has not finished ``kill_after_s`` after it was submitted
      is taken for hung: it comes back as ``hung`` and the transport gives up
      (a running call cannot be cancelled through the contract);
    * with ``watch`` (a :class:`~campaign.service.transport.heartbeat.HeartbeatWatch` under MPI), a worker rank
      silent for its timeout makes the transport give up; its task stays in
      flight (which one it was is not known) and is proposed again on resume.

    Parameters
    ----------
    make_executor : callable
        ``make_executor() -> Executor`` whose workers run ``executor_task``
        (see :func:`executor_initializer`); called again after a break.
    n : int
        Worker slots.
    kind : str
        ``processes``, ``mpi`` (with ``comm``) or ``dask``, as the run is recorded.

    Which slot holds which task, and since when it counts, is kept in a
    :class:`~campaign.service.transport.base.WorkerBook`, as by the other transports.
    """

    def __init__(self, make_executor, n, capacity=1, kill_after_s=900.0, max_fruitless=3, name="executor",
                 kind="processes", comm=None, watch=None):
        self.make_executor, self.capacity, self.kill_after_s = make_executor, capacity, kill_after_s
        self.max_fruitless, self.name, self.kind, self.comm, self.watch = max_fruitless, name, kind, comm, watch
        with stop_signals_blocked():
            self.executor = make_executor()
        self.book = WorkerBook(range(1, n + 1))
        self.futures = {}  # future -> (worker, task)
        self.breaks = {}  # candidate -> breaks of the executor while it was in flight
        self.restarts = 0

    def send(self, worker, task):
        # The contract does not say when a task starts: its evaluation counts from its submission.
        self.book.hold(worker, task, counted=True)
        with stop_signals_blocked():  # an executor may start its processes (and threads) on submit
            future = self.executor.submit(executor_task, task, worker)
        self.futures[future] = (worker, task)

    def poll(self, timeout):
        from concurrent.futures import FIRST_COMPLETED, wait

        if self.watch is not None and not self.lost:
            self.lost.extend(self.watch.silent())  # its tasks stay in flight: no outcome, no strike
        if not self.futures:
            time.sleep(min(timeout, 0.001))
            return []
        done, _ = wait(list(self.futures), timeout=timeout, return_when=FIRST_COMPLETED)
        out, broken = [], []
        for fut in done:
            worker, task = self.futures.pop(fut)
            self._collect(fut, worker, task, out, broken)
        if broken:
            self._restart(out, broken)
        self._watch(out)
        return out

    def _collect(self, fut, worker, task, out, broken):
        """The outcome of a finished future; one that failed means the executor broke under it."""
        from campaign.service.evaluator import LOST, failed_evaluation

        if not self.book.answered(worker, task.eval_id):
            return  # a slot given up (hung): its late outcome is not wanted
        error = fut.exception()
        if error is None:
            out.append((worker, fut.result()))
            return
        broken.append(task)  # evaluate() never raises: the executor itself failed
        out.append((worker, failed_evaluation(task, LOST, f"{self.name}: {type(error).__name__}: {error}", worker)))

    def _watch(self, out):
        """Give up on the first task past ``kill_after_s`` since its submission (a running
        call cannot be stopped through the contract)."""
        from campaign.service.evaluator import HUNG

        late = self.book.overdue(self.kill_after_s)
        if not late or self.lost:
            return
        w, eval_id = late[0]
        self.book.running[w] = eval_id  # the engine does not say what runs: the overdue task is taken for it
        message = (f"{self.name}: an evaluation ran past evaluation.kill_after_s = {self.kill_after_s:g} s "
                   "(a running call cannot be stopped)")
        self.book.fail(w, HUNG, message, out, "evaluation.kill_after_s")
        self.book.give_up(w, message)
        self.futures = {f: (v, t) for f, (v, t) in self.futures.items() if v != w}

    def _restart(self, out, broken):
        """A new executor after a break; the tasks still on the old one come back as lost."""
        from campaign.service.evaluator import LOST, failed_evaluation

        for fut, (worker, task) in self.futures.items():
            out.append((worker, failed_evaluation(task, LOST, f"{self.name} broke", worker)))
            broken.append(task)
        for w in self.workers:
            self.book.clear(w)
        for task in broken:
            key = (task.chain_id, task.step, task.parent, task.detail, task.verify_subcell)
            self.breaks[key] = self.breaks.get(key, 0) + 1
        self.futures = {}
        self.executor.shutdown(wait=False, cancel_futures=True)
        worst = max(self.breaks.values(), default=0)
        if worst > self.max_fruitless:
            self.lost.append(f"{self.name}: a worker process died {worst} times while the same candidate was "
                             "in flight (a candidate that kills its worker?); giving up")
            return
        self.restarts += 1
        print(f"ccm-campaign: {self.name}: a worker died; starting a new executor", file=sys.stderr, flush=True)
        with stop_signals_blocked():
            self.executor = self.make_executor()

    def close(self, grace_s=10.0):
        for fut in self.futures:
            fut.cancel()
        running = [f for f in self.futures if not f.done()]
        if running:
            from concurrent.futures import wait

            wait(running, timeout=grace_s)
        clean = all(f.done() for f in running)
        self.executor.shutdown(wait=clean, cancel_futures=True)
        return clean

    def describe(self):
        out = {"transport": self.kind, "workers": len(self.workers), "executor": self.name}
        if self.comm is not None:
            from campaign.service.transport.mpi import mpi_library

            out.update(mpi_size=self.comm.Get_size(), master_evaluates=False, **mpi_library())
        return out


#: The evaluator of an executor's worker process (built by :func:`executor_initializer`).
_WORKER = {}


def executor_initializer(config, deadline_s):
    """Initializer of an executor's worker processes: pin threads, build and warm the evaluator."""
    ignore_stop_signals()
    pin_threads()
    from campaign.service.evaluator import build_evaluator

    evaluator = build_evaluator(config)
    evaluator.warm_up()
    _WORKER.update(evaluator=evaluator, deadline_s=deadline_s)


def executor_task(task, worker):
    """What an executor runs for one task (a module-level function, so it pickles by name)."""
    return run_task(_WORKER["evaluator"], task, _WORKER["deadline_s"], worker)


def process_pool_executor(config, n, deadline_s):
    """``make_executor`` for :class:`ExecutorTransport`: a spawn ``ProcessPoolExecutor`` of ``n`` processes."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    def make():
        return ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=executor_initializer,
                                   initargs=(config, deadline_s))

    return make
