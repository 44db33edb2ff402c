"""A local pool of spawned worker processes, one pipe each, watched and replaced."""

from __future__ import annotations

import sys
import time

from campaign.service.transport.base import (BookedTransport, WorkerBook, ignore_stop_signals, pin_threads,
                                            run_task, stop_signals_blocked)


class PoolTransport(BookedTransport):
    """``n`` spawned worker processes, each on its own pipe, watched and replaced.

    Spawn (not fork) keeps the workers free of the master's state and safe to
    use alongside MPI or threads. The master warms the solver first so that
    the numba cache is written once, before any worker starts.

    A worker announces each task it starts, so the master knows which task a
    worker was evaluating and for how long. A worker that dies is replaced (its
    running task comes back as ``crashed``, the others it held as ``lost``); one
    whose evaluation runs past ``kill_after_s`` is killed and replaced (the task
    comes back as ``hung``). One pipe per worker means a killed worker cannot
    leave a shared queue locked. After ``max_fruitless`` replacements in a row
    with no result in between (workers that cannot even start) the transport
    stops replacing and reports the worker in :attr:`lost`.
    """

    kind = "processes"

    def __init__(self, config, n, deadline_s, capacity=1, kill_after_s=900.0, max_fruitless=None):
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.config, self.deadline_s, self.capacity, self.kill_after_s = config, deadline_s, capacity, kill_after_s
        self.max_fruitless = 2 * n + 2 if max_fruitless is None else max_fruitless
        self.fruitless = 0  # replacements since the last result
        self.replacements = 0
        self.book = WorkerBook(range(1, n + 1))
        self.procs, self.conns = {}, {}
        for w in self.workers:
            self._start(w)

    def _start(self, w):
        here, there = self.ctx.Pipe()
        self.procs[w] = self.ctx.Process(target=_pool_worker, args=(self.config, w, self.deadline_s, there),
                                         name=f"ccm-worker-{w}", daemon=True)
        with stop_signals_blocked():
            self.procs[w].start()
        there.close()
        self.conns[w] = here
        self.book.clear(w)

    def send(self, worker, task):
        self.book.hold(worker, task)
        try:
            self.conns[worker].send(task)
        except OSError:  # the worker is dead; poll() finds out and reports the task
            pass

    def poll(self, timeout):
        from multiprocessing.connection import wait

        out = []
        by_conn = {self.conns[w]: w for w in self.workers}
        for conn in wait(list(by_conn), max(timeout, 1e-4)):
            w = by_conn[conn]
            try:
                while conn.poll():
                    self._receive(w, conn.recv(), out)
            except (EOFError, OSError):
                pass  # died: found below
        self._watch(out)
        return out

    def _receive(self, w, message, out):
        kind, payload = message
        if kind == "start":
            self.book.started(w, payload)
            return
        self.fruitless = 0
        if self.book.answered(w, payload.extra.get("eval_id")):
            out.append((w, payload))

    def _watch(self, out):
        """Replace dead workers and kill those evaluating past ``kill_after_s``."""
        from campaign.service.evaluator import CRASHED, HUNG

        for w in list(self.workers):
            if self.procs[w].exitcode is not None:
                self._replace(w, CRASHED, f"worker process {w} died (exit code {self.procs[w].exitcode})", out)
        for w, _ in self.book.overdue(self.kill_after_s):
            self.procs[w].kill()
            self.procs[w].join(5.0)
            self._replace(w, HUNG, f"worker process {w} killed: evaluation ran past evaluation.kill_after_s = "
                                   f"{self.kill_after_s:g} s", out, wall_clock="evaluation.kill_after_s")

    def _replace(self, w, status, message, out, wall_clock=""):
        self.book.fail(w, status, message, out, wall_clock)
        self.conns[w].close()
        if self.fruitless >= self.max_fruitless:
            self.book.give_up(w, f"{message}; {self.fruitless} replacements in a row without a result, giving up")
            return
        self.replacements += 1
        self.fruitless += 1
        print(f"ccm-campaign: {message}; starting a new one", file=sys.stderr, flush=True)
        self._start(w)

    def close(self, grace_s=10.0):
        for w in self.workers:
            try:
                self.conns[w].send(None)
            except OSError:
                pass
        end = time.monotonic() + grace_s
        clean = True
        for proc in self.procs.values():
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(5.0)
                clean = False
        return clean

    def describe(self):
        return {"transport": self.kind, "workers": len(self.workers)}


def _pool_worker(config, worker, deadline_s, conn):
    """Body of one pool process."""
    ignore_stop_signals()  # the master decides when to stop
    pin_threads()
    from campaign.service.evaluator import build_evaluator

    evaluator = build_evaluator(config)
    evaluator.warm_up()
    while (task := _next_pool_task(conn)) is not None:
        conn.send(("start", task.eval_id))
        conn.send(("done", run_task(evaluator, task, deadline_s, worker)))


def _next_pool_task(conn):
    """The next task, or None on STOP or once the master is gone (e.g. after kill -9)."""
    try:
        return conn.recv()
    except (EOFError, OSError):
        return None
