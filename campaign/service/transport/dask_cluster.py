"""Evaluations on a ``dask.distributed`` cluster, for clusters without MPI (``parallel.backend: dask``).

The cluster is either started here on this machine (``parallel.dask_scheduler: null``: a
``LocalCluster`` of ``--processes N`` single-threaded worker processes) or one that is
already running, named by its scheduler's address (``tcp://host:8786``) or by the JSON
file ``dask scheduler --scheduler-file`` wrote. Tasks go through the client's
``concurrent.futures`` executor, so :class:`~campaign.service.transport.executor.ExecutorTransport`
does the rest, exactly as with a process pool or ``mpi4py.futures``: the scheduler keeps
the deterministic consumption order, and the campaign's digest is the serial one.

Only imported for that backend: ``dask`` and ``distributed`` are an optional extra
(``pip install 'ccm-campaign[dask]'``).
"""

from __future__ import annotations

import logging
import os

from distributed import Client, LocalCluster, WorkerPlugin

from campaign.service.transport.base import stop_signals_blocked
from campaign.service.transport.executor import ExecutorTransport, executor_initializer


class EvaluatorPlugin(WorkerPlugin):
    """Builds and warms the evaluator in every worker (also one that joins later)."""

    def __init__(self, config, deadline_s):
        self.config, self.deadline_s = config, deadline_s

    def setup(self, worker):
        executor_initializer(self.config, self.deadline_s)


class _ClientExecutor:
    """The client's executor with the ``shutdown(wait, cancel_futures)`` of the standard
    contract (dask's has no ``cancel_futures``: its futures are cancelled on shutdown)."""

    def __init__(self, client):
        # pure=False: every submission is evaluated; dask must not answer a retry from a cache
        self.inner = client.get_executor(pure=False)

    def submit(self, fn, *args):
        return self.inner.submit(fn, *args)

    def shutdown(self, wait=True, cancel_futures=False):
        self.inner.shutdown(wait=wait)


class DaskTransport(ExecutorTransport):
    """:class:`ExecutorTransport` on a dask client; closing it also closes the client (and the
    cluster, if it was started here)."""

    def __init__(self, client, cluster, capacity=1, kill_after_s=900.0):
        self.client, self.cluster = client, cluster
        n = max(1, sum(client.nthreads().values()))
        super().__init__(lambda: _ClientExecutor(client), n, capacity, kill_after_s, name="dask.distributed",
                         kind="dask")

    def close(self, grace_s=10.0):
        clean = super().close(grace_s)
        self.client.close(timeout=grace_s)
        if self.cluster is not None:
            self.cluster.close(timeout=grace_s)
        return clean

    def describe(self):
        return {**super().describe(), "dask_scheduler": str(self.client.scheduler.address),
                "dask_local_cluster": self.cluster is not None}


def dask_transport(config, processes, deadline_s, capacity=1, kill_after_s=900.0):
    """A :class:`DaskTransport` for ``config`` (its ``parallel.dask_scheduler``).

    Parameters
    ----------
    processes : int or None
        Worker processes of a cluster started here (default: the machine's cores).
    """
    client, cluster = connect(config.data["parallel"]["dask_scheduler"], processes)
    client.register_plugin(EvaluatorPlugin(config, deadline_s), name="ccm-campaign-evaluator")
    return DaskTransport(client, cluster, capacity, kill_after_s)


def connect(scheduler, processes=None, threads=False):
    """``(client, cluster)``: a client of the scheduler named by ``scheduler`` (cluster None),
    or of a ``LocalCluster`` started here when ``scheduler`` is None.

    ``threads``: the local workers are threads of this process (tests; the evaluations
    then share its GIL).
    """
    with stop_signals_blocked():  # the cluster's processes and threads start with the signals ignored
        if scheduler is not None:
            if os.path.isfile(scheduler):
                return Client(scheduler_file=scheduler), None
            return Client(scheduler), None
        n = processes or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=not threads, dashboard_address=None,
                               silence_logs=logging.ERROR)
        return Client(cluster), cluster
