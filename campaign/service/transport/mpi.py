"""MPI ranks as workers: the master's transport (rank 0), the worker loop, and what the
job runs on. ``mpi4py`` is imported only inside functions (first by :func:`mpi_comm`), so
serial and pool runs never initialise MPI."""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
import traceback

from campaign.service.transport.base import Backoff, BookedTransport, WorkerBook, run_task
from campaign.service.transport.heartbeat import heartbeats_granted
from campaign.service.transport.local import ThreadWorker

#: MPI message tags of the master/worker protocol (TAG_HEARTBEAT, 16, is the heartbeat's).
TAG_TASK, TAG_RESULT, TAG_STOP, TAG_BYE, TAG_START, TAG_FATAL = 11, 12, 13, 14, 15, 17

#: Statuses used on the master side (strings, so this module needs no numpy).
CRASHED_STATUS, HUNG_STATUS = "crashed", "hung"

#: Longest sleep of the MPI master's polling loop (s). Every wake-up takes the GIL from the
#: master's own evaluating thread; with a queued task per worker (``parallel.prefetch``)
#: a result collected a few ms late costs no worker any time. Measured on the main job
#: at 250 steps a chain (docs/scaling.md): 5 ms and Python's default switch interval
#: run it 4.7 % faster than 1 ms and a 1 ms switch interval, with the same digest.
MASTER_POLL_CAP_S = 5e-3


def mpi_comm():
    """``MPI.COMM_WORLD``; the only place that imports ``mpi4py.MPI``."""
    from mpi4py import MPI

    return MPI.COMM_WORLD


def mpi_abort(code):
    """Abort every rank (no hang when the master fails); a no-op without MPI."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None:
        mpi.COMM_WORLD.Abort(code)


class MPITransport(BookedTransport):
    """Master side of the MPI protocol (rank 0).

    Workers are ranks 1..size-1, plus rank 0 itself in a thread when
    ``master_evaluates``. Sends are non-blocking and polling uses
    ``Iprobe`` with an exponential backoff, so the master never blocks in a
    receive and never spins a core.

    Liveness: a worker rank announces each task it starts and sends a
    heartbeat every ``heartbeat_timeout_s / 6`` from a thread, where the MPI
    library grants ``MPI_THREAD_SERIALIZED`` or more (see :func:`start_heartbeat`).
    A rank silent for ``heartbeat_timeout_s`` is taken for dead (only where ranks
    beat: elsewhere silence proves nothing), one evaluating a task for
    longer than ``kill_after_s`` (or the master's own evaluating thread) for
    hung, and one that reports an internal error for failed. MPI cannot
    replace a rank, so the worker goes to :attr:`lost`, its running task comes
    back as ``crashed``/``hung`` and the others as ``lost``, and the scheduler
    checkpoints and stops; :meth:`close` then returns False so that the job is
    aborted rather than left waiting in ``MPI_Finalize``.
    """

    kind = "mpi"

    def __init__(self, comm, evaluator, deadline_s, master_evaluates, capacity=1, kill_after_s=900.0,
                 heartbeat_timeout_s=30.0):
        self.comm, self.capacity = comm, capacity
        self.kill_after_s, self.heartbeat_timeout_s = kill_after_s, heartbeat_timeout_s
        self.remote = list(range(1, comm.Get_size()))
        self._local_results = queue.Queue()
        self.local = ThreadWorker(evaluator, deadline_s, 0, self._local_results) if master_evaluates else None
        self.book = WorkerBook(([0] if self.local else []) + self.remote)
        self.last_seen = dict.fromkeys(self.remote, time.monotonic())
        # Workers beat only where the library grants MPI_THREAD_SERIALIZED or more
        # (start_heartbeat); without beats a busy or idle rank is silent, so silence proves nothing.
        self.silence_is_death = heartbeats_granted()
        self._sends = []
        self._backoff = Backoff(cap=MASTER_POLL_CAP_S)

    def send(self, worker, task):
        self.book.hold(worker, task)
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
                    self._done(*self._local_results.get_nowait(), out)
                except queue.Empty:
                    break
            current = self.local.current if self.local is not None else None
            if current is not None and self.book.running[0] != current[0] and 0 not in self.book.gone:
                self.book.started(0, *current)
            while self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
                source, tag = status.Get_source(), status.Get_tag()
                self._receive(source, tag, self.comm.recv(source=source, tag=tag), out)
            self._watch(out)
            if out:
                self._backoff.reset()
                return out
            left = end - time.monotonic()
            if left <= 0:
                return []
            self._backoff.sleep(left)

    def _receive(self, source, tag, message, out):
        self.last_seen[source] = time.monotonic()
        if tag == TAG_RESULT:
            self._done(source, message, out)
        elif tag == TAG_START:
            self.book.started(source, message)
        elif tag == TAG_FATAL:
            self._lose(source, CRASHED_STATUS, f"worker rank {source} failed: {message}", out)

    def _done(self, worker, ev, out):
        if self.book.answered(worker, ev.extra.get("eval_id")):
            out.append((worker, ev))

    def _watch(self, out):
        for w, _ in self.book.overdue(self.kill_after_s):
            if w in self.workers:
                who = "the master's evaluating thread" if w == 0 else f"worker rank {w}"
                self._lose(w, HUNG_STATUS, f"{who} hung: evaluation ran past evaluation.kill_after_s = "
                                           f"{self.kill_after_s:g} s", out, "evaluation.kill_after_s")
        now = time.monotonic()
        for w in [r for r in self.remote if r in self.workers] if self.silence_is_death else []:
            if now - self.last_seen[w] > self.heartbeat_timeout_s:
                self._lose(w, CRASHED_STATUS, f"worker rank {w} is dead: nothing heard for "
                                              f"parallel.heartbeat_timeout_s = {self.heartbeat_timeout_s:g} s", out,
                           "parallel.heartbeat_timeout_s")

    def _lose(self, w, status, message, out, wall_clock=""):
        self.book.fail(w, status, message, out, wall_clock)
        self.book.give_up(w, message)

    def close(self, grace_s=10.0):
        """Tell every worker to stop and wait for its goodbye (late results are dropped).

        False if a worker did not answer in time or was lost.
        """
        from mpi4py import MPI

        gone = self.book.gone
        alive = [r for r in self.remote if r not in gone]
        for rank in alive:
            self._sends.append(self.comm.isend(None, dest=rank, tag=TAG_STOP))
        clean = self.local.stop(grace_s) if self.local and 0 not in gone else not self.local
        waiting, end = set(alive), time.monotonic() + grace_s
        status, backoff = MPI.Status(), Backoff()
        while waiting and time.monotonic() < end:
            if self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
                self.comm.recv(source=status.Get_source(), tag=status.Get_tag())
                if status.Get_tag() == TAG_BYE:
                    waiting.discard(status.Get_source())
                backoff.reset()
            else:
                backoff.sleep()
        if not waiting and not gone:  # every worker has received its STOP, so the sends are complete
            MPI.Request.Waitall(self._sends)
        return clean and not waiting and not gone

    def describe(self):
        return {
            "transport": self.kind,
            "workers": len(self.workers),
            "mpi_size": self.comm.Get_size(),
            "master_evaluates": self.local is not None,
            **mpi_library(),
        }


def mpi_library():
    """Which MPI library mpi4py runs on, and the launcher, as plain strings."""
    from mpi4py import MPI

    return {"mpi_library": MPI.Get_library_version().strip().splitlines()[0], "launcher": launcher_name()}


def launcher_name():
    """The launcher that started this process, from its environment (``""`` if none)."""
    env = os.environ
    if "SLURM_STEP_ID" in env or ("SLURM_JOB_ID" in env and "PMI_SIZE" in env):
        return "srun (Slurm)"
    if "OMPI_COMM_WORLD_SIZE" in env:
        return "mpirun (Open MPI)"
    if "HYDRA_CONTROL_FD" in env or "PMI_FD" in env or "PMI_PORT" in env:
        return "mpiexec (Hydra: MPICH / Intel MPI)"
    if "PMI_SIZE" in env or "PMIX_RANK" in env:
        return "a PMI launcher"
    return ""


def mpi_worker(comm, evaluator, deadline_s, beat=None):
    """Worker rank loop: evaluate tasks from rank 0 until told to stop.

    Announces every task it starts; ``beat`` (see :func:`start_heartbeat`,
    started before the warm-up) tells the master it is alive. Evaluation errors come back as
    statuses (see :func:`run_task`); anything else that goes wrong here is a
    bug: it is reported to the master (which checkpoints and stops the run)
    and this rank then only waits for the STOP.
    """
    from mpi4py import MPI

    rank, status, backoff = comm.Get_rank(), MPI.Status(), Backoff()
    mpi = beat.lock if beat else threading.Lock()  # every MPI call here takes turns with the heartbeat's
    failed = False
    try:
        while True:
            with mpi:
                arrived = comm.Iprobe(source=0, tag=MPI.ANY_TAG, status=status)
                message = comm.recv(source=0, tag=status.Get_tag()) if arrived else None
            if not arrived:
                backoff.sleep()
                continue
            backoff.reset()
            if status.Get_tag() == TAG_STOP:
                if beat:
                    beat.stop()
                comm.send(None, dest=0, tag=TAG_BYE)
                return
            if failed:
                continue
            try:
                with mpi:
                    comm.send(message.eval_id, dest=0, tag=TAG_START)
                ev = run_task(evaluator, message, deadline_s, rank)
                with mpi:
                    comm.send(ev, dest=0, tag=TAG_RESULT)
            except Exception:  # noqa: BLE001 - tell the master, which checkpoints, instead of hanging
                traceback.print_exc()
                sys.stderr.flush()
                failed = True
                with mpi:
                    comm.send(traceback.format_exc(limit=1).strip().splitlines()[-1], dest=0, tag=TAG_FATAL)
    finally:
        if beat:
            beat.stop()


