"""In-process evaluation: the master itself (serial runs), or a thread of the master
(MPI with few ranks, where rank 0 evaluates too)."""

from __future__ import annotations

import queue
import threading
import time

from campaign.service.transport.base import run_task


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
    """An evaluation slot in a thread of the master process (MPI with few ranks).

    Outcomes go to ``results`` (a queue the transport drains); :attr:`current` says
    which task the thread evaluates and since when.
    """

    def __init__(self, evaluator, deadline_s, worker, results):
        self.worker, self.results = worker, results
        self.current = None  # (eval_id, monotonic start) of the task being evaluated
        self.tasks = queue.Queue()
        self.thread = threading.Thread(
            target=self._loop, args=(evaluator, deadline_s), name=f"evaluator-{worker}", daemon=True
        )
        self.thread.start()

    def _loop(self, evaluator, deadline_s):
        while (task := self.tasks.get()) is not None:
            self.current = (task.eval_id, time.monotonic())
            ev = run_task(evaluator, task, deadline_s, self.worker)
            self.current = None
            self.results.put((self.worker, ev))

    def send(self, task):
        self.tasks.put(task)

    def stop(self, grace_s):
        self.tasks.put(None)
        self.thread.join(grace_s)
        return not self.thread.is_alive()
