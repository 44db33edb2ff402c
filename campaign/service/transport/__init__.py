"""Where evaluations run: in-process, on a spawn pool, on MPI ranks, or on any concurrent.futures
executor (a process pool, ``mpi4py.futures``, a ``dask.distributed`` cluster).

All transports offer the same small interface to the scheduler:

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

One module per transport: :mod:`.local` (serial, and the master's evaluating
thread), :mod:`.pool` (spawned processes), :mod:`.executor` (the Executor
contract), :mod:`.dask_cluster` (a ``dask.distributed`` client behind it),
:mod:`.mpi` (ranks) and :mod:`.heartbeat` (the ranks' liveness). What they share,
the worker book of which worker holds which task and the failing and giving up of
workers among it, is in :mod:`.base`.

``mpi4py`` is imported only by :func:`mpi_comm` (and the MPI code it serves), so
serial and pool runs never initialise MPI; nothing here imports numpy at import.
Under MPI, rank 0 is the master; with ``master_evaluates`` it also evaluates in a
thread so that ``-n 2`` keeps both cores busy (the master
loop itself sleeps between polls and needs little CPU).
"""

from campaign.service.transport.base import (STOP_SIGNALS, THREAD_VARS, Backoff, BookedTransport, UrgentStop,
                                            WorkerBook, ignore_stop_signals, pin_threads, run_task,
                                            stop_signals_blocked)
from campaign.service.transport.executor import (ExecutorTransport, executor_initializer, executor_task,
                                                process_pool_executor)
from campaign.service.transport.heartbeat import (TAG_HEARTBEAT, Heartbeat, HeartbeatWatch, heartbeat_watch,
                                                 heartbeats_granted, start_heartbeat)
from campaign.service.transport.local import SerialTransport, ThreadWorker
from campaign.service.transport.mpi import (MASTER_POLL_CAP_S, TAG_BYE, TAG_FATAL, TAG_RESULT, TAG_START, TAG_STOP,
                                           TAG_TASK, MPITransport, launcher_name, mpi_abort, mpi_comm, mpi_library,
                                           mpi_worker)
from campaign.service.transport.pool import PoolTransport

__all__ = [
    "STOP_SIGNALS", "THREAD_VARS", "Backoff", "BookedTransport", "UrgentStop", "WorkerBook", "ignore_stop_signals",
    "pin_threads", "run_task", "stop_signals_blocked", "ExecutorTransport", "executor_initializer", "executor_task",
    "process_pool_executor", "TAG_HEARTBEAT", "Heartbeat", "HeartbeatWatch", "heartbeat_watch",
    "heartbeats_granted", "start_heartbeat", "SerialTransport", "ThreadWorker", "MASTER_POLL_CAP_S", "TAG_BYE",
    "TAG_FATAL", "TAG_RESULT", "TAG_START", "TAG_STOP", "TAG_TASK", "MPITransport", "launcher_name", "mpi_abort",
    "mpi_comm", "mpi_library", "mpi_worker", "PoolTransport",
]
