"""What every transport shares: signals, threads, the task runner, polling, and the worker book.

:class:`WorkerBook` is the one record of which worker holds which task, which one it is
evaluating since when, and of the workers given up; every transport keeps its workers in
one, so that failing a worker's tasks and giving a worker up are written once.
Nothing here imports numpy or MPI (the console script imports this first).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

class UrgentStop(BaseException):
    """Raised by a second interrupt while the scheduler waits for results (in ``poll``).

    A BaseException so that :func:`~campaign.service.evaluator.evaluate` does
    not turn it into a status when the wait is an in-process evaluation. The
    scheduler's state is consistent whenever it waits, so it checkpoints. Defined
    here, in a module without numpy, so that the signal handler imports nothing.
    """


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


#: The signals the master handles (a checkpoint, then exit 3) and workers ignore.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_stop_signals():
    """Workers leave SIGINT/SIGTERM to the master, which checkpoints and stops them.

    A no-op outside the main thread (a worker that is a thread, e.g. of a dask worker,
    where Python cannot set handlers: the process's main thread decides there).
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


@contextlib.contextmanager
def stop_signals_blocked():
    """Start worker processes (or the threads that start them) in this block: they begin
    with SIGINT/SIGTERM ignored, and the master loses none that arrives meanwhile.

    A spawned process inherits an ignored disposition through exec (its signal mask it
    does not: multiprocessing clears it), so a Ctrl-C sent to the whole process group,
    as a terminal does, cannot kill a worker while it imports, before it ignores the
    signals itself (:func:`ignore_stop_signals`). Meanwhile the signals are also blocked
    in this thread: one that arrives stays pending (Linux never drops a blocked signal)
    and reaches the master's own handler, put back, when the block ends. Outside the
    main thread, where Python cannot change handlers, only the block applies.
    """
    previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    main = threading.current_thread() is threading.main_thread()
    handlers = {sig: signal.signal(sig, signal.SIG_IGN) for sig in STOP_SIGNALS} if main else {}
    try:
        yield
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)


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


class WorkerBook:
    """Which worker holds which task, and which task it evaluates since when.

    Attributes
    ----------
    workers : list of int
        The workers in service (a worker given up leaves it).
    held : dict
        worker -> {eval_id: Task} sent to it and not answered.
    running : dict
        worker -> eval_id of the task it evaluates (None: none, or not known).
    since : dict
        eval_id -> ``time.monotonic()`` from which the task's evaluation counts: when the
        worker announced it, or (where the engine does not say) when it was sent.
    lost : list of str
        Why workers were given up (the scheduler checkpoints and stops on any).
    """

    def __init__(self, workers):
        self.workers = list(workers)
        self.held, self.running, self.since = {}, {}, {}
        self.lost, self.gone = [], set()
        for w in self.workers:
            self.clear(w)

    def clear(self, w):
        """Start ``w`` afresh (a new or replacement worker): it holds nothing."""
        for eval_id in self.held.get(w, {}):
            self.since.pop(eval_id, None)
        self.held[w], self.running[w] = {}, None

    def hold(self, w, task, counted=False):
        """``w`` was sent ``task``; ``counted``: its evaluation counts from now on."""
        self.held[w][task.eval_id] = task
        if counted:
            self.since[task.eval_id] = time.monotonic()

    def started(self, w, eval_id, at=None):
        """``w`` announced that it evaluates ``eval_id``, since ``at`` (``time.monotonic()``; default now)."""
        self.running[w] = eval_id
        self.since[eval_id] = time.monotonic() if at is None else at

    def answered(self, w, eval_id):
        """``w`` returned the outcome of ``eval_id``; False if ``w`` was given up (drop it)."""
        if w in self.gone:
            return False
        if self.running[w] == eval_id:
            self.running[w] = None
        self.held[w].pop(eval_id, None)
        self.since.pop(eval_id, None)
        return True

    def overdue(self, limit_s):
        """``(worker, eval_id)`` of the tasks evaluated for longer than ``limit_s``, oldest first."""
        now = time.monotonic()
        late = [(t, w, e) for w in self.workers for e in self.held[w]
                if (t := self.since.get(e)) is not None and now - t > limit_s]
        return [(w, e) for _, w, e in sorted(late)]

    def fail(self, w, status, message, out, wall_clock=""):
        """Append to ``out`` an outcome for every task ``w`` holds and forget them: the one it
        evaluates gets ``status`` (and ``wall_clock``, the key of the limit that decided it,
        if any), the others ``lost`` (sent again at no cost)."""
        from campaign.service.evaluator import LOST, failed_evaluation

        for eval_id, task in self.held[w].items():
            if eval_id == self.running[w]:
                out.append((w, failed_evaluation(task, status, message, w, wall_clock)))
            else:
                out.append((w, failed_evaluation(task, LOST, message, w)))
        self.clear(w)

    def give_up(self, w, message):
        """Take ``w`` out of service for good, saying why in :attr:`lost`."""
        if w in self.workers:
            self.workers.remove(w)
        self.gone.add(w)
        self.lost.append(message)


class BookedTransport:
    """Base of the transports that keep their workers in a :class:`WorkerBook` (``self.book``):
    the scheduler reads ``workers`` and ``lost`` from it."""

    book: WorkerBook

    @property
    def workers(self):
        return self.book.workers

    @property
    def lost(self):
        return self.book.lost
