"""The worker book every transport keeps: who holds what, what runs since when, failing
a worker's tasks and giving a worker up (written once, in transport.base)."""

import time

import numpy as np

from campaign.service.evaluator import CRASHED, LOST, Task
from campaign.service.transport import MPITransport, PoolTransport, WorkerBook
from campaign.service.transport.executor import ExecutorTransport


def task(i):
    return Task(i, 0, i, np.zeros((0, 5)), 1.0, 0, 0)


def test_failing_a_worker_gives_its_running_task_the_status_and_the_others_lost():
    book = WorkerBook([1, 2])
    for i in (10, 11):
        book.hold(1, task(i))
    book.hold(2, task(12))
    book.started(1, 11)
    out = []
    book.fail(1, CRASHED, "worker 1 is dead", out, "parallel.heartbeat_timeout_s")
    got = {ev.extra["eval_id"]: (w, ev.status, ev.extra.get("wall_clock", "")) for w, ev in out}
    assert got == {10: (1, LOST, ""), 11: (1, CRASHED, "parallel.heartbeat_timeout_s")}
    assert book.held[1] == {} and book.running[1] is None and list(book.held[2]) == [12]
    book.give_up(1, "worker 1 is dead")
    assert book.workers == [2] and book.lost == ["worker 1 is dead"] and not book.answered(1, 10)


def test_overdue_counts_from_the_start_or_from_the_sending_when_counted():
    book = WorkerBook([1, 2])
    book.hold(1, task(1))  # sent, not started: not counted
    book.hold(2, task(2), counted=True)  # an engine that does not say when a task starts
    assert book.overdue(0.0) == [(2, 2)]
    book.started(1, 1, at=time.monotonic() - 10.0)
    assert book.overdue(5.0) == [(1, 1)] and book.overdue(0.0) == [(1, 1), (2, 2)]
    assert book.answered(1, 1) and book.overdue(0.0) == [(2, 2)] and book.running[1] is None


def test_every_transport_that_tracks_workers_keeps_them_in_the_one_book():
    for cls in (PoolTransport, MPITransport, ExecutorTransport):
        assert "book" in cls.__init__.__code__.co_names, cls
        assert not any(name in vars(cls) for name in ("held", "running", "workers", "lost")), cls
