"""Where evaluations run: in-process, on a spawn pool, on MPI ranks, or on any concurrent.futures executor.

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

``mpi4py`` is imported only by :func:`mpi_comm`, so serial and pool runs never
initialise MPI. Under MPI, rank 0 is the master; with ``master_evaluates`` it
also evaluates in a thread so that ``-n 2`` keeps both cores busy (the master
loop itself sleeps between polls and needs little CPU).
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import sys
import threading
import time
import traceback

class UrgentStop(BaseException):
    """Raised by a second interrupt while the scheduler waits for results (in ``poll``).

    A BaseException so that :func:`~campaign.service.evaluator.evaluate` does
    not turn it into a status when the wait is an in-process evaluation. The
    scheduler's state is consistent whenever it waits, so it checkpoints. Defined
    here, in a module without numpy, so that the signal handler imports nothing.
    """


#: MPI message tags of the master/worker protocol.
TAG_TASK, TAG_RESULT, TAG_STOP, TAG_BYE, TAG_START, TAG_HEARTBEAT, TAG_FATAL = 11, 12, 13, 14, 15, 16, 17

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
    """Workers leave SIGINT/SIGTERM to the master, which checkpoints and stops them."""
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


#: Longest sleep of the MPI master's polling loop (s). Every wake-up takes the GIL from the
#: master's own evaluating thread; with a queued task per worker (``parallel.prefetch``)
#: a result collected a few ms late costs no worker any time. Measured on the main job
#: at 250 steps a chain (docs/scaling.md): 5 ms and Python's default switch interval
#: run it 4.7 % faster than 1 ms and a 1 ms switch interval, with the same digest.
MASTER_POLL_CAP_S = 5e-3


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


# -- local process pool -----------------------------------------------------
class PoolTransport:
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
        self.workers = list(range(1, n + 1))
        self.lost = []  # why workers were given up (the scheduler stops on any)
        self.procs, self.conns, self.held, self.running = {}, {}, {}, {}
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
        self.held[w] = {}  # eval_id -> Task sent and not answered
        self.running[w] = None  # (eval_id, monotonic start) of the task being evaluated

    def send(self, worker, task):
        self.held[worker][task.eval_id] = task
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
            self.running[w] = (payload, time.monotonic())
            return
        self.running[w] = None
        self.fruitless = 0
        self.held[w].pop(payload.extra.get("eval_id"), None)
        out.append((w, payload))

    def _watch(self, out):
        """Replace dead workers and kill those evaluating past ``kill_after_s``."""
        from campaign.service.evaluator import CRASHED, HUNG

        now = time.monotonic()
        for w in list(self.workers):
            proc, running = self.procs[w], self.running[w]
            if proc.exitcode is not None:
                self._replace(w, CRASHED, f"worker process {w} died (exit code {proc.exitcode})", out)
            elif running is not None and now - running[1] > self.kill_after_s:
                proc.kill()
                proc.join(5.0)
                self._replace(w, HUNG, f"worker process {w} killed: evaluation ran past "
                                       f"evaluation.kill_after_s = {self.kill_after_s:g} s", out,
                              wall_clock="evaluation.kill_after_s")

    def _replace(self, w, status, message, out, wall_clock=""):
        _fail_held(self.held[w], self.running[w], w, status, message, out, wall_clock)
        self.conns[w].close()
        if self.fruitless >= self.max_fruitless:
            self.workers.remove(w)
            self.lost.append(f"{message}; {self.fruitless} replacements in a row without a result, giving up")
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


# -- any concurrent.futures executor --------------------------------------------
class ExecutorTransport:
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
    * with ``watch`` (a :class:`HeartbeatWatch` under MPI), a worker rank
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
        ``processes`` or ``mpi`` (with ``comm``), as the run is recorded.
    """

    def __init__(self, make_executor, n, capacity=1, kill_after_s=900.0, max_fruitless=3, name="executor",
                 kind="processes", comm=None, watch=None):
        self.make_executor, self.capacity, self.kill_after_s = make_executor, capacity, kill_after_s
        self.max_fruitless, self.name, self.kind, self.comm, self.watch = max_fruitless, name, kind, comm, watch
        with stop_signals_blocked():
            self.executor = make_executor()
        self.workers = list(range(1, n + 1))
        self.futures = {}  # future -> (worker, task, monotonic submit time)
        self.lost = []
        self.breaks = {}  # candidate -> breaks of the executor while it was in flight
        self._sent = {}  # eval_id -> Task, until its outcome is returned
        self.restarts = 0

    def send(self, worker, task):
        self._sent[task.eval_id] = task
        with stop_signals_blocked():  # an executor may start its processes (and threads) on submit
            future = self.executor.submit(executor_task, task, worker)
        self.futures[future] = (worker, task, time.monotonic())

    def poll(self, timeout):
        from concurrent.futures import FIRST_COMPLETED, wait

        from campaign.service.evaluator import HUNG, LOST, failed_evaluation

        if self.watch is not None and not self.lost:
            self.lost += self.watch.silent()  # its tasks stay in flight: no outcome, no strike
        if not self.futures:
            time.sleep(min(timeout, 0.001))
            return []
        done, _ = wait(list(self.futures), timeout=timeout, return_when=FIRST_COMPLETED)
        out, broken = [], False
        for fut in done:
            worker, task, _ = self.futures.pop(fut)
            error = fut.exception()
            if error is None:
                out.append((worker, fut.result()))
            else:  # the executor broke under this task (or another one)
                broken = True
                out.append((worker, failed_evaluation(task, LOST, f"{self.name}: {type(error).__name__}: {error}",
                                                      worker)))
        if broken:
            self._restart(out)
        for _, ev in out:
            self._sent.pop(ev.extra.get("eval_id"), None)
        now = time.monotonic()
        for fut, (worker, task, t0) in list(self.futures.items()):
            if now - t0 > self.kill_after_s and not self.lost:
                self.lost.append(f"{self.name}: an evaluation ran past evaluation.kill_after_s = "
                                 f"{self.kill_after_s:g} s (a running call cannot be stopped)")
                out.append((worker, failed_evaluation(task, HUNG, self.lost[-1], worker, "evaluation.kill_after_s")))
                del self.futures[fut]
        return out

    def _restart(self, out):
        """A new executor after a break; the tasks still held on the old one come back as lost."""
        from campaign.service.evaluator import LOST, failed_evaluation

        for fut, (worker, task, _) in self.futures.items():
            out.append((worker, failed_evaluation(task, LOST, f"{self.name} broke", worker)))
        lost = [ev.extra["eval_id"] for _, ev in out if ev.status == LOST]
        in_flight = [t for t in self._sent.values() if t.eval_id in lost]
        for task in in_flight:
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
            out.update(mpi_size=self.comm.Get_size(), master_evaluates=False, **mpi_library())
        return out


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
    return HeartbeatWatch(comm, timeout_s) if _heartbeats_granted(executor=True) else None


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
        self.workers = ([0] if self.local else []) + self.remote
        self.lost, self.gone = [], set()
        now = time.monotonic()
        self.last_seen = dict.fromkeys(self.remote, now)
        # Workers beat only where the library grants MPI_THREAD_SERIALIZED or more
        # (start_heartbeat); without beats a busy or idle rank is silent, so silence proves nothing.
        self.silence_is_death = _heartbeats_granted()
        self.held = {w: {} for w in self.workers}
        self.running = dict.fromkeys(self.workers)
        self._sends = []
        self._backoff = Backoff(cap=MASTER_POLL_CAP_S)

    def send(self, worker, task):
        self.held[worker][task.eval_id] = task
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
            if self.local is not None and self.local.current is not None:
                self.running[0] = self.local.current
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
            self.running[source] = (message, time.monotonic())
        elif tag == TAG_FATAL:
            self._lose(source, CRASHED_STATUS, f"worker rank {source} failed: {message}", out)

    def _done(self, worker, ev, out):
        if worker in self.gone:
            return
        self.running[worker] = None
        self.held[worker].pop(ev.extra.get("eval_id"), None)
        out.append((worker, ev))

    def _watch(self, out):
        now = time.monotonic()
        for w in list(self.workers):
            running = self.running[w]
            if running is not None and now - running[1] > self.kill_after_s:
                who = "the master's evaluating thread" if w == 0 else f"worker rank {w}"
                self._lose(w, HUNG_STATUS, f"{who} hung: evaluation ran past evaluation.kill_after_s = "
                                           f"{self.kill_after_s:g} s", out, "evaluation.kill_after_s")
            elif w != 0 and self.silence_is_death and now - self.last_seen[w] > self.heartbeat_timeout_s:
                self._lose(w, CRASHED_STATUS, f"worker rank {w} is dead: nothing heard for "
                                              f"parallel.heartbeat_timeout_s = {self.heartbeat_timeout_s:g} s", out,
                           "parallel.heartbeat_timeout_s")

    def _lose(self, w, status, message, out, wall_clock=""):
        _fail_held(self.held[w], self.running[w], w, status, message, out, wall_clock)
        self.held[w] = {}
        self.workers.remove(w)
        self.gone.add(w)
        self.lost.append(message)

    def close(self, grace_s=10.0):
        """Tell every worker to stop and wait for its goodbye (late results are dropped).

        False if a worker did not answer in time or was lost.
        """
        from mpi4py import MPI

        alive = [r for r in self.remote if r not in self.gone]
        for rank in alive:
            self._sends.append(self.comm.isend(None, dest=rank, tag=TAG_STOP))
        clean = self.local.stop(grace_s) if self.local and 0 not in self.gone else not self.local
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
        if not waiting and not self.gone:  # every worker has received its STOP, so the sends are complete
            MPI.Request.Waitall(self._sends)
        return clean and not waiting and not self.gone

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


#: Statuses used on the master side (strings, so this module needs no numpy).
CRASHED_STATUS, HUNG_STATUS = "crashed", "hung"


def _heartbeats_granted(executor=False):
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
    allows none (see :func:`_heartbeats_granted`; the master then relies on ``evaluation.kill_after_s``)."""
    return Heartbeat(comm, heartbeat_timeout_s / 6.0) if _heartbeats_granted(executor) else None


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


def _fail_held(held, running, w, status, message, out, wall_clock=""):
    """Append to ``out`` a failed outcome for every task ``held`` by worker ``w``: the one
    it was ``running`` ((eval_id, start) or None) gets ``status`` (and ``wall_clock``, the
    key of the limit that decided it, if any), the others ``LOST``."""
    from campaign.service.evaluator import LOST, failed_evaluation

    current = running[0] if running is not None else None
    for eval_id, task in held.items():
        if eval_id == current:
            out.append((w, failed_evaluation(task, status, message, w, wall_clock)))
        else:
            out.append((w, failed_evaluation(task, LOST, message, w)))
