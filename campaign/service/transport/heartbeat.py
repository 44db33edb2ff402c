"""Liveness of worker ranks: a heartbeat thread on each worker, the master's watch of them,
and which MPI thread levels allow them."""

from __future__ import annotations

import threading
import time

#: MPI message tag of a heartbeat (the other tags of the protocol: :mod:`.mpi`).
TAG_HEARTBEAT = 16


def heartbeats_granted(executor=False):
    """True where worker ranks send heartbeats from a second thread.

    A rank of :func:`mpi_worker` needs ``MPI_THREAD_SERIALIZED``: its loop and its
    heartbeat take turns through one lock (:attr:`Heartbeat.lock`). An executor's
    rank (``executor``) needs ``MPI_THREAD_MULTIPLE``: the executor makes MPI calls
    of its own, which that lock cannot cover. Below that a rank is silent while it
    evaluates, and a master-driven ping would not help: the only thread allowed to
    answer it is the one busy in the evaluation. There the master has no silence
    verdict and relies on ``evaluation.kill_after_s`` (and the launcher, which ends
    the job when a rank dies).
    """
    from mpi4py import MPI

    return MPI.Query_thread() >= (MPI.THREAD_MULTIPLE if executor else MPI.THREAD_SERIALIZED)


def start_heartbeat(comm, heartbeat_timeout_s, executor=False):
    """A :class:`Heartbeat` every ``heartbeat_timeout_s / 6`` s, or None where the thread level
    allows none (see :func:`heartbeats_granted`; the master then relies on ``evaluation.kill_after_s``)."""
    return Heartbeat(comm, heartbeat_timeout_s / 6.0) if heartbeats_granted(executor) else None


class Heartbeat:
    """A daemon thread sending an empty TAG_HEARTBEAT message to rank 0 every ``interval_s``.

    Each beat is sent holding :attr:`lock`; the rank's other MPI calls take it too, so that
    under ``MPI_THREAD_SERIALIZED`` no two threads are ever in MPI at once.
    """

    def __init__(self, comm, interval_s):
        self.comm, self.interval_s = comm, interval_s
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="heartbeat", daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.stopped.wait(self.interval_s):
            with self.lock:
                self.comm.send(None, dest=0, tag=TAG_HEARTBEAT)

    def stop(self):
        self.stopped.set()
        self.thread.join(self.interval_s + 1.0)


class HeartbeatWatch:
    """Master side of the :class:`Heartbeat` of worker ranks that serve an MPI executor.

    The heartbeats travel on ``comm`` (``COMM_WORLD``), apart from the
    executor's own communicator; :meth:`silent` drains them and names the
    ranks not heard from for ``timeout_s``.
    """

    def __init__(self, comm, timeout_s):
        self.comm, self.timeout_s = comm, timeout_s
        self.last_seen = dict.fromkeys(range(1, comm.Get_size()), time.monotonic())

    def silent(self):
        from mpi4py import MPI

        status = MPI.Status()
        while self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_HEARTBEAT, status=status):
            self.comm.recv(source=status.Get_source(), tag=TAG_HEARTBEAT)
            self.last_seen[status.Get_source()] = time.monotonic()
        now = time.monotonic()
        return [f"worker rank {r} is dead: nothing heard for parallel.heartbeat_timeout_s = {self.timeout_s:g} s"
                for r, t in sorted(self.last_seen.items()) if now - t > self.timeout_s]


def heartbeat_watch(comm, timeout_s):
    """A :class:`HeartbeatWatch` of an executor's ranks, or None where they send no heartbeats
    (below ``MPI_THREAD_MULTIPLE``: the executor's own MPI calls cannot be serialised with them)."""
    return HeartbeatWatch(comm, timeout_s) if heartbeats_granted(executor=True) else None
