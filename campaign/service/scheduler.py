"""Master logic: keep every worker busy with candidates from many chains.

The scheduler owns the chains (pure ask/tell objects), a transport (where
evaluations run) and the in-memory :class:`~campaign.service.store.CampaignState`
that is checkpointed to the store. Its loop:

1. fill every free worker slot: detail re-evaluations first, then the chain
   with the fewest candidates in flight proposes its next step. When chains
   are fewer than slots, a chain gets several steps in flight at once
   (speculation); the chain discards those mutated from a parent that was
   replaced, so the trajectory is the one of one step at a time;
2. poll for finished evaluations, log each one, and tell it to its chain;
3. checkpoint on a timer, on a stop request and at the end.

Budgets are per chain (each chain's stopping rule); nothing here counts
evaluations globally, so which chain gets how many steps never depends on
timing. A circuit breaker (a stopping rule on each chain's consumed steps)
stops chains in which almost every evaluation fails.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque

import numpy as np

from campaign.search.stopping import StoppingRule
from campaign.service.evaluator import CRASHED, HUNG, INFEASIBLE, LOST, OK, TIMEOUT, Task
from campaign.service.store import fill_value, plain_scalar
from campaign.service.transport import UrgentStop  # noqa: F401 - raised by the signal handler, caught here

#: Outcomes of :meth:`Scheduler.run`.
COMPLETE, INTERRUPTED, BROKEN, WORKER_LOST = "complete", "interrupted", "circuit_breaker", "worker_lost"

#: Outcomes decided by the wall clock or by a dying worker rather than by the
#: candidate's counted work: evaluated once more before the outcome is consumed.
RETRIED = (TIMEOUT, CRASHED, HUNG)
#: Of those, the ones decided by a clock by definition, with the config key of the limit
#: behind each: a store that consumed one is not reproducible. A ``crashed`` outcome is
#: one too when a wall-clock limit declared its worker dead (``Evaluation.extra["wall_clock"]``,
#: e.g. heartbeat silence).
CLOCK_KEYS = {TIMEOUT: "evaluation.deadline_s", HUNG: "evaluation.kill_after_s"}
WALL_CLOCK = tuple(CLOCK_KEYS)
#: Most clock verdicts the store names (``meta["wall_clock_verdicts"]``; all are counted).
VERDICTS_KEPT = 20
#: Attempts of a candidate before a RETRIED outcome is consumed as a rejection.
ATTEMPTS = 2

#: Start of the stop reason of a chain the circuit breaker stopped.
BREAKER_REASON = "circuit breaker"


class CircuitBreaker(StoppingRule):
    """Stops a chain once at least ``max_failure_fraction`` of its last ``window`` consumed steps failed.

    A stopping rule, so it judges what the chain consumed, in step order, and
    nothing else: speculative outcomes that were discarded never count, and the
    window is read from the chain's history, which the store keeps. Its verdict
    (at which step, if any, a chain trips) is therefore the same for every
    number of workers, every arrival order, and across interrupt and resume.
    A tripped chain stops; the campaign ends with status ``circuit_breaker``
    once every chain is done, if any chain tripped.

    Parameters
    ----------
    window : int
        >= 1.
    max_failure_fraction : float
        In (0, 1]. A failure is any status but ``converged``, except that an
        ``infeasible`` step stops counting once the chain has consumed a converged
        one: its scene can then be analysed, and a design space in which most
        mutations of the current design cannot be (the paper's mutation with the
        rest rule ``void`` at a mature design: 95 % and more of 50 steps in a row)
        is the search's business, not a broken scene. Solver failures and errors
        always count.
    """

    step_limit = None

    def __init__(self, window=50, max_failure_fraction=0.95):
        self.window, self.max_failure_fraction = int(window), float(max_failure_fraction)
        self._counted = {}  # id(chain) -> (chain, step, failures): done() is asked many times a step
        self.reason = (f"{BREAKER_REASON}: at least {self.max_failure_fraction:.0%} of the last {self.window} "
                       "consumed steps failed")

    def failures(self, chain):
        """Failed steps among the chain's last ``window`` consumed ones (None while fewer were consumed)."""
        step = getattr(chain, "step", None)  # consumed steps never change: count once per step
        cached = self._counted.get(id(chain))
        if step is not None and cached is not None and cached[0] is chain and cached[1] == step:
            return cached[2]
        recent = chain.recent_statuses(self.window)
        analysed = chain.counts.get(OK, 0) > 0
        failed = None if len(recent) < self.window else sum(counts_as_failure(s, analysed) for s in recent)
        if step is not None:
            self._counted[id(chain)] = (chain, step, failed)
        return failed

    def done(self, chain):
        failed = self.failures(chain)
        return failed is not None and failed >= self.max_failure_fraction * self.window

    def __repr__(self):
        return f"CircuitBreaker({self.window}, {self.max_failure_fraction})"


def counts_as_failure(status, analysed):
    """Whether the breaker counts a step of this status; ``analysed``: the chain has converged once."""
    return status != OK and not (analysed and status == INFEASIBLE)


def tripped(drivers):
    """Drivers whose chain the circuit breaker stopped."""
    return [d for d in drivers if (d.chain.stop_reason or "").startswith(BREAKER_REASON)]


def breaker_message(drivers):
    """Why the campaign stopped: the tripped chains and their commonest failure statuses."""
    broken = tripped(drivers)
    counts = {}
    for d in broken:
        analysed = d.chain.counts.get(OK, 0) > 0
        for status, n in d.chain.counts.items():
            if counts_as_failure(status, analysed):  # what the breaker counted
                counts[status] = counts.get(status, 0) + n
    top = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[:3])
    ids = ", ".join(str(d.chain_id) for d in broken)
    return (f"{BREAKER_REASON}: {len(broken)} of {len(drivers)} chains stopped ({ids}): "
            f"{broken[0].chain.stop_reason[len(BREAKER_REASON) + 2:]} ({top}); "
            "the scene, target or solver settings are probably broken")


class ChainDriver:
    """One chain plus the master-side bookkeeping the store needs.

    Parameters
    ----------
    chain : HillClimberChain
    record : ChainRecord
        Filled as steps are consumed (accepted designs, best design).
    """

    def __init__(self, chain, record):
        self.chain, self.record = chain, record
        self.queue = deque()  # proposed, not yet dispatched
        self.live = {}  # eval_id -> Candidate, in flight and not superseded
        self.arrived = {}  # step -> log row of its outcome, not yet consumed
        self.step_extra = {}  # consumed step -> (terms, wall time), until the next checkpoint
        self.recent = {}  # consumed step -> (Candidate, Evaluation), until the next checkpoint
        self.changes = 0  # accepted mutations in this run, for the display
        self.steps_at_start = chain.step
        self.detail_pending = False
        self.verify_pending = False
        self.verify_subcell = 0  # evaluation.verify_subcell: the best design's verification (0: none)
        self._best_step = chain.best_step
        self.portfolio = None  # PortfolioGroups shared by the chains, if the campaign has one
        self.history_keep = 0  # recent steps the chain must keep in memory (the circuit breaker's window)

    @property
    def chain_id(self):
        return self.chain.chain_id

    @property
    def in_flight(self):
        return len(self.queue) + len(self.live)

    @property
    def accept_estimate(self):
        """Acceptance probability of the next step, from this run's steps (prior 1/3 when few)."""
        return (self.changes + 1.0) / (self.chain.step - self.steps_at_start + 3.0)

    @property
    def accept_rate(self):
        """Accepted mutations per consumed step in this run."""
        return self.changes / max(1, self.chain.step - self.steps_at_start)

    def next_candidate(self):
        """The next candidate to dispatch, proposing one if none is queued (None if none)."""
        if not self.queue:
            self.queue.extend(self.chain.propose(1))
        return self.queue.popleft() if self.queue else None

    def tell(self, ev, row, log, wall_time):
        """Give one outcome to the chain and record what it consumed."""
        cand = self.live.pop(ev.extra.get("eval_id"), None)
        report = self.chain.tell([ev])
        if cand is not None and ev.step not in report.ignored:
            self.arrived[ev.step] = row
            self.recent[ev.step] = (cand, ev)
        for step in report.consumed:
            log.mark_used(self.arrived.pop(step))
            self.step_extra[step] = (self.recent[step][1].terms, wall_time)
        if report.discarded:
            gone = set(report.discarded)
            self.queue = deque(c for c in self.queue if c.step not in gone)
            self.live = {k: c for k, c in self.live.items() if c.step not in gone}
            for step in gone:
                self.arrived.pop(step, None)
                self.recent.pop(step, None)
        self._note_best(report.consumed)

    def _note_best(self, consumed):
        chain = self.chain
        if chain.best_step != self._best_step and chain.best_step in consumed:
            cand, ev = self.recent[chain.best_step]
            self.record.best = _design_entry(cand, ev, terms=dict(chain.best_terms or {}))
            self._best_step = chain.best_step
        if chain.last_accept_step in consumed and self.recent[chain.last_accept_step][0].kind == "mutation":
            self.changes += 1

    def flush(self):
        """Move this checkpoint's accepted designs into the record; refresh history and state."""
        self.record.state = self.chain.state_dict()
        history = self.record.state["history"]
        start = self.chain.history_start
        accepted = np.flatnonzero(history["accepted"]) + start
        for step in accepted[accepted > self.record.last_accepted_step]:
            if int(step) in self.recent:
                self.record.accepted.append(_design_entry(*self.recent[int(step)]))
        extend_history(self.record, history, self.step_extra, start)
        self.record.done = bool(self.chain.done)
        self.record.stop_reason = self.chain.stop_reason or ""
        self.recent = {s: v for s, v in self.recent.items() if s >= self.chain.step}  # arrived early
        self.step_extra = {}

    def stored(self):
        """The store holds this checkpoint: the chain forgets all but its recent history."""
        self.chain.forget_history(self.history_keep)

    def needs_detail(self):
        best = self.record.best
        return (
            self.chain.done and best is not None and not self.detail_pending
            and (self.record.detail is None or self.record.detail.get("step") != best["step"])
        )

    def needs_verification(self):
        """The chain is done and its best design lacks a verification at ``verify_subcell``."""
        best, verified = self.record.best, self.record.verified
        return (
            self.verify_subcell > 0 and self.chain.done and best is not None and not self.verify_pending
            and (verified is None or verified.get("step") != best["step"]
                 or verified.get("subcell") != self.verify_subcell)
        )

    def settled(self):
        """Nothing of this chain is left to do: done, re-analysed and verified."""
        return (self.chain.done and not self.needs_detail() and not self.detail_pending
                and not self.needs_verification() and not self.verify_pending)


def useful_share(depth, accept):
    """Expected consumed share of ``depth`` candidates in flight from one parent.

    Step j of them (j = 0 .. depth-1) is consumed only if none of the j before
    it was accepted, with probability (1 - accept)**j; the share is the mean.
    """
    if accept <= 0.0:
        return 1.0
    return (1.0 - (1.0 - accept) ** depth) / (depth * accept)


def useful_depth(accept, min_share, cap=64):
    """Largest speculation depth (>= 1) whose :func:`useful_share` is at least ``min_share``."""
    depth = 1
    while depth < cap and useful_share(depth + 1, accept) >= min_share:
        depth += 1
    return depth


def _what(task):
    """What a task evaluates, in words: ``chain 3 step 17``, or a best design's record."""
    if task.verify_subcell:
        return f"chain {task.chain_id} best design's verification at subcell {task.verify_subcell} (step {task.step})"
    if task.detail:
        return f"chain {task.chain_id} best design's re-analysis (step {task.step})"
    return f"chain {task.chain_id} step {task.step}"


def strike_key(task):
    """Identity of a candidate across runs: kind, chain, step and the proposal's parent."""
    kind = "verify" if task.verify_subcell else "detail" if task.detail else "step"
    return f"{kind}:{task.chain_id}:{task.step}:{task.parent}"


def _design_entry(cand, ev, terms=None):
    design = ev.scored_design(cand.design)  # at the load of the scored prefix (objective.best_prefix)
    entry = {
        "step": int(cand.step),
        "objective": float(ev.objective),
        "masks": np.array(design.masks),
        "load": float(design.load),
        "path": np.asarray(ev.extra.get("path", np.zeros((0, 2))), dtype=float).reshape(-1, 2),
    }
    if terms is not None:
        entry["terms"] = {k: float(v) for k, v in terms.items()}
    return entry


def extend_history(record, history, step_extra, start=0):
    """Append the steps consumed since the last checkpoint to ``record.history``.

    ``history`` is the chain's history from step ``start`` on (it must hold
    every step the record has not).

    Besides the chain's own columns: ``terms.<name>`` (the candidate's
    objective terms), ``current.<name>`` and ``best.<name>`` (those of the
    current and best design after the step), ``n_<status>`` (cumulative
    counts) and ``wall_time`` (campaign seconds when consumed). Earlier steps
    are kept as they are (their terms are no longer in memory).
    """
    columns = record.history
    last = record.last_history_row()
    current = {k[len("current."):]: v for k, v in last.items() if k.startswith("current.")}
    best = {k[len("best."):]: v for k, v in last.items() if k.startswith("best.")}
    counts = {k: v for k, v in last.items() if k.startswith("n_")}
    prev_best = last.get("best_objective", math.inf)
    for step in range(record.steps, start + len(history["step"])):
        i = step - start
        terms, wall = step_extra.get(step, (None, math.nan))
        terms = {k: float(v) for k, v in (terms or {}).items()}
        status = str(history["status"][i])
        counts[f"n_{status}"] = counts.get(f"n_{status}", 0) + 1
        if history["accepted"][i]:
            current = terms
        elif not math.isfinite(history["current_objective"][i]):
            current = {}  # a restart: the new epoch has no scored current design yet
        if history["best_objective"][i] < prev_best:
            best, prev_best = terms, history["best_objective"][i]
        row = {c: plain_scalar(history[c][i]) for c in history}
        row["wall_time"] = float(wall)
        row.update({f"terms.{k}": v for k, v in terms.items()})
        row.update({f"current.{k}": v for k, v in current.items()})
        row.update({f"best.{k}": v for k, v in best.items()})
        row.update(counts)
        _append_row(columns, row)


def _append_row(columns, row):
    """Add one row; a new column is back-filled, a missing cell filled (see fill_value)."""
    i = len(columns["step"]) if columns else 0
    for key in row:
        if key not in columns:
            columns[key] = [fill_value(key)] * i
    for key, col in columns.items():
        col.append(row.get(key, fill_value(key)))


class Scheduler:
    """Dynamic dispatch of chain candidates to a transport's workers.

    Parameters
    ----------
    drivers : list of ChainDriver
    transport : object
        See :mod:`campaign.service.transport`.
    state : CampaignState
        Its evaluation log and chain records are updated in place.
    store : object
        ``write(state)``; see :mod:`campaign.service.store`.
    speculation : "auto" or int
        Most candidates of one chain in flight at once. ``auto``: the number
        of worker slots divided by the number of unfinished chains, rounded up,
        and at most :func:`useful_depth` of the chain's acceptance rate.
    checkpoint_interval_s : float
        Seconds between checkpoints (stretched to 20 store writes' time when
        writes get slow, so a big store does not eat the run).
    progress : object, optional
        ``update(view)`` is called about 4 times a second; ``close()`` at the end.
    elapsed_before : float
        Campaign seconds spent in earlier runs (for the history's wall time).
    min_useful_share : float
        With ``speculation: auto``, the expected share of a chain's in-flight
        evaluations that will be consumed (not discarded) is kept at least this.
    """

    def __init__(self, drivers, transport, state, store, speculation="auto",
                 checkpoint_interval_s=30.0, progress=None, elapsed_before=0.0, min_useful_share=0.8):
        self.drivers = {d.chain_id: d for d in drivers}
        self.transport, self.state, self.store = transport, state, store
        self.speculation, self.progress = speculation, progress
        self.min_useful_share = min_useful_share
        self.checkpoint_interval_s = checkpoint_interval_s
        self.load = dict.fromkeys(transport.workers, 0)
        self.inflight = {}  # eval_id -> (driver, task, worker, t_submit wall, t_submit monotonic)
        self.next_eval_id = max(int(state.meta.get("next_eval_id", 0)),
                                int(max(state.evaluations.columns["eval_id"], default=-1)) + 1)
        self.t0 = time.monotonic()
        self.cpu0 = time.process_time()
        self.elapsed_before = elapsed_before
        self.finished_this_run = 0
        self.steps_at_start = sum(d.chain.step for d in drivers)
        self.message = ""
        self.retry = deque()  # (driver, task, worker that failed it or None) to evaluate once more
        self.waiting = False  # in transport.poll (where a second interrupt may raise UrgentStop)
        self.consistent = True  # False while a result is half told (never checkpointed then)
        self.clock_rows = {}  # eval_id -> verdict text, of logged step rows a clock decided (until written)
        self.record_verdicts = []  # verdicts behind best-design records since the last checkpoint
        state.meta.setdefault("strikes", {})
        state.meta.setdefault("clock_strikes", {})  # strike key -> the clock limit behind an earlier strike

    # -- the loop ---------------------------------------------------------
    def run(self, stop_requested=lambda: None):
        """Run until every chain is done or a stop is requested.

        Parameters
        ----------
        stop_requested : callable
            Returns a reason (str) to stop, or None; polled every loop.

        Returns
        -------
        str
            :data:`COMPLETE`, :data:`INTERRUPTED` or :data:`BROKEN` (every chain
            done, some stopped by the circuit breaker); the store holds a
            checkpoint of the final state in every case.
        """
        next_checkpoint = time.monotonic() + self.checkpoint_interval_s
        next_view = 0.0
        outcome = None
        while outcome is None:
            reason = stop_requested()
            if reason:
                self.message, outcome = reason, INTERRUPTED
                break
            if self.transport_lost():
                self.message, outcome = "; ".join(self.transport.lost), WORKER_LOST
                break
            self._fill()
            if self._finished():
                outcome = BROKEN if tripped(self.drivers.values()) else COMPLETE
                if outcome == BROKEN:
                    self.message = breaker_message(list(self.drivers.values()))
                break
            try:
                self.waiting = True
                results = self.transport.poll(0.05)
            except UrgentStop as stop:
                self.message, outcome = str(stop), INTERRUPTED
                break
            finally:
                self.waiting = False
            for worker, ev in results:
                self.consistent = False  # an exception before the end of _handle leaves torn state
                self._handle(worker, ev)
                self.consistent = True
            now = time.monotonic()
            if now >= next_checkpoint:
                self.checkpoint("running")
                next_checkpoint = now + max(self.checkpoint_interval_s, 20.0 * getattr(self.store, "last_write_s", 0.0))
            if self.progress is not None and now >= next_view:
                self.progress.update(self.view())
                next_view = now + 0.25
        self.checkpoint(outcome)  # the store status: complete, interrupted, circuit_breaker or worker_lost
        if self.progress is not None:
            self.progress.update(self.view())
        return outcome

    def transport_lost(self):
        """Messages of workers the transport lost and could not replace."""
        return list(getattr(self.transport, "lost", ()))

    def _finished(self):
        return not self.inflight_live() and all(d.settled() for d in self.drivers.values())

    def inflight_live(self):
        """Tasks in flight whose result is still wanted."""
        return [e for e, (d, task, *_) in self.inflight.items() if task.detail or e in d.live]

    # -- dispatch ---------------------------------------------------------
    def _fill(self):
        for worker in self.transport.workers:
            while self.load[worker] < self.transport.capacity:
                picked = self._next_task(worker)
                if picked is None:
                    break
                self._send(worker, *picked)

    def _next_task(self, worker):
        """What ``worker`` evaluates next: a retry it may take, else new work, else (with no
        other worker to take it) a retry it failed itself (None: nothing for it now)."""
        return self._retry(worker, own=False) or self._new_task() or self._retry(worker, own=True)

    def _retry(self, worker, own):
        """The first wanted retry ``worker`` may take (None if none), dropping unwanted ones.

        A task its worker lost is anyone's. A retry after a timeout, crash or hang goes to
        another worker than the one that failed it, so that the second attempt does not meet
        the same machine and load (``own`` False); the failing worker takes it (``own``)
        only when no other worker is left, and then after the new work queued before it.
        """
        alone = len(self.transport.workers) <= 1
        for entry in list(self.retry):
            d, task, failed_on = entry
            if not (task.detail or task.eval_id in d.live):  # no longer wanted
                self.retry.remove(entry)
            elif failed_on is None or failed_on != worker or (own and alone):
                self.retry.remove(entry)
                return d, self._renumber(d, task)
        return None

    def _new_task(self):
        """A best design's re-analysis or verification, else the next candidate of a chain."""
        for d in self.drivers.values():
            if d.needs_detail():
                d.detail_pending = True
                best = d.record.best
                return d, self._task(d, best["step"], best["masks"], best["load"], None, detail=True)
            if d.needs_verification():
                d.verify_pending = True
                best = d.record.best
                return d, self._task(d, best["step"], best["masks"], best["load"], None, detail=True,
                                     verify_subcell=d.verify_subcell)
        active = [d for d in self.drivers.values() if not d.chain.done]
        limit = self._speculation_limit(len(active))
        for d in sorted(active, key=lambda d: (d.in_flight, d.chain.step, d.chain_id)):
            if d.in_flight >= limit:
                break
            if self.speculation == "auto" and d.in_flight >= useful_depth(d.accept_estimate, self.min_useful_share):
                continue
            cand = d.next_candidate()
            if cand is not None:
                return d, self._task(d, cand.step, cand.design.masks, cand.design.load, cand.parent, cand=cand)
        return None

    def _speculation_limit(self, n_active):
        """Most candidates of one chain in flight: ``speculation``, or with ``auto`` the free
        slots per unfinished chain (each chain further capped by :func:`useful_depth`)."""
        if self.speculation != "auto":
            return int(self.speculation)
        slots = len(self.transport.workers) * self.transport.capacity
        return max(1, math.ceil(slots / max(1, n_active)))

    def _task(self, d, step, masks, load, parent, cand=None, detail=False, verify_subcell=0):
        rec = d.record
        task = Task(self.next_eval_id, d.chain_id, int(step), np.asarray(masks), float(load),
                    rec.scene, rec.target, detail=detail, parent=parent, verify_subcell=verify_subcell,
                    threshold=math.inf if cand is None else float(cand.threshold))
        if cand is not None:
            d.live[task.eval_id] = cand
        self.next_eval_id += 1
        return task

    def _renumber(self, d, task):
        """The same task under a new evaluation id (one id per attempt in the log)."""
        again = dataclasses.replace(task, eval_id=self.next_eval_id)
        if not task.detail:
            d.live[again.eval_id] = d.live.pop(task.eval_id)
        self.next_eval_id += 1
        return again

    def _send(self, worker, d, task):
        self.inflight[task.eval_id] = (d, task, worker, time.time(), time.monotonic())
        self.load[worker] += 1
        self.transport.send(worker, task)

    # -- results ----------------------------------------------------------
    def _handle(self, worker, ev):
        """Log one result and tell its chain."""
        eval_id = ev.extra.get("eval_id")
        d, task, _, t_submit, _ = self.inflight.pop(eval_id)
        self.load[worker] -= 1
        self.finished_this_run += 1
        row = self._log(ev, task, worker, t_submit)
        reason = self._clock_reason(task, ev)
        if self._again(d, task, ev, worker, reason):
            return
        if reason and task.detail:
            self.record_verdicts.append(f"{_what(task)}: {reason}")  # a best design's record: consumed now
        elif reason:
            self.clock_rows[eval_id] = f"{_what(task)}: {reason}"
        if task.verify_subcell:
            d.verify_pending = False
            d.record.verified = ev.extra.get("verified") or {
                "step": task.step, "subcell": task.verify_subcell, "status": ev.status,
                "message": str(ev.extra.get("message", ""))}
            return
        if task.detail:
            d.detail_pending = False
            detail = dict(ev.extra.get("detail") or {})
            detail["step"] = task.step
            detail["status"] = ev.status
            d.record.detail = detail
            return
        d.tell(ev, row, self.state.evaluations, self.elapsed())
        if d.portfolio is not None:
            d.portfolio.advance()  # portfolio checkpoints: decided on consumed outcomes only
        if d.chain.done:
            d.queue.clear()

    def _again(self, d, task, ev, worker, clock_reason=""):
        """Queue ``task`` for another attempt if its outcome is not final; True if queued.

        A task a dead worker only held (``lost``) is sent again at no cost. A
        ``timeout``, ``crashed`` or ``hung`` outcome counts a strike against the
        candidate (kept in the store, so that a run stopped by a lost MPI rank
        remembers it) and is consumed only at the second strike: a passing
        overload or a worker killed for another reason does not decide a step,
        and a candidate that deterministically kills its worker is consumed as
        a rejection, so a resume moves past it. The second attempt goes to
        another worker than ``worker`` (see :meth:`_retry`), so that two attempts
        do not meet the same load.
        """
        if ev.status == LOST:
            self.retry.append((d, task, None))
            return True
        if ev.status not in RETRIED:
            return False
        strikes = self.state.meta["strikes"]
        key = strike_key(task)
        strikes[key] = strikes.get(key, 0) + 1
        if strikes[key] >= ATTEMPTS:
            return False
        if clock_reason:
            self.state.meta["clock_strikes"][key] = clock_reason
        self.retry.append((d, task, worker))
        return True

    def _clock_reason(self, task, ev):
        """Why a clock decided this outcome, e.g. ``timeout (evaluation.deadline_s)`` ("" if none did).

        Timeouts and hung evaluations by definition; a ``crashed`` one whose worker a
        wall-clock limit declared dead (``extra["wall_clock"]``); and a retried outcome
        consumed after an earlier attempt that a clock decided (without that strike the
        candidate would have had another attempt).
        """
        key = ev.extra.get("wall_clock") or CLOCK_KEYS.get(ev.status)
        if key:
            return f"{ev.status} ({key})"
        earlier = self.state.meta["clock_strikes"].get(strike_key(task)) if ev.status in RETRIED else None
        return f"{ev.status} after an earlier attempt's {earlier}" if earlier else ""

    def _log(self, ev, task, worker, t_submit):
        log = self.state.evaluations
        row = log.append(
            eval_id=task.eval_id, chain=task.chain_id, step=task.step, status=ev.status,
            objective=math.nan if ev.objective is None else float(ev.objective), used=False,
            detail=task.detail, worker=int(worker), t_submit=t_submit,
            t_start=float(ev.extra.get("t_start", math.nan)), t_end=float(ev.extra.get("t_end", math.nan)),
            message=str(ev.extra.get("message", "")),
        )
        return row
    # -- checkpoint and view ----------------------------------------------
    def elapsed(self):
        """Campaign seconds so far, earlier runs included."""
        return self.elapsed_before + time.monotonic() - self.t0

    def checkpoint(self, status):
        """Bring the records up to date and write the store."""
        for d in self.drivers.values():
            d.flush()
        meta = self.state.meta
        meta["status"] = status
        meta["elapsed_s"] = self.elapsed()
        meta["updated"] = time.time()
        meta["next_eval_id"] = self.next_eval_id
        meta["message"] = self.message
        self._note_clock_verdicts(meta)
        meta["strikes"] = {k: n for k, n in meta["strikes"].items() if not self._strike_settled(k)}
        meta["clock_strikes"] = {k: v for k, v in meta["clock_strikes"].items() if k in meta["strikes"]}
        if meta.get("runs"):  # this run's cost on the master (for docs/scaling.md)
            meta["runs"][-1].update(
                wall_s=time.monotonic() - self.t0, master_cpu_s=time.process_time() - self.cpu0,
                evaluations=self.finished_this_run, checkpoint_write_s=getattr(self.store, "last_write_s", 0.0),
            )
        # Mid-run, outcomes that arrived but are not consumed yet stay in memory (their ``used``
        # may change); a final checkpoint writes them as they are.
        self.state.evaluations.held = ({row for d in self.drivers.values() for row in d.arrived.values()}
                                       if status == "running" else set())
        self.store.write(self.state)  # appends the new rows and drops them from memory
        kept = set(self.state.evaluations.columns["eval_id"])
        self.clock_rows = {e: v for e, v in self.clock_rows.items() if e in kept}  # the rest were not consumed
        for d in self.drivers.values():
            d.stored()

    def _note_clock_verdicts(self, meta):
        """Name in ``meta`` every clock verdict the campaign consumed since the last checkpoint
        (a step's outcome, a best design's re-analysis or verification); any makes the store
        not reproducible, for good (``reproducible`` is sticky). The first
        :data:`VERDICTS_KEPT` are named (``wall_clock_verdicts``), all are counted.

        A step's row is final once consumed (``used``); the others were not consumed yet,
        or never will be (speculative ones discarded), and wait in :attr:`clock_rows`.
        """
        cols = self.state.evaluations.columns
        used = dict(zip(cols["eval_id"], cols["used"]))
        verdicts = self.record_verdicts + [self.clock_rows.pop(e) for e in list(self.clock_rows) if used.get(e)]
        self.record_verdicts = []
        names = meta.setdefault("wall_clock_verdicts", [])
        names += [v for v in verdicts if v not in names][: max(0, VERDICTS_KEPT - len(names))]
        meta["wall_clock_verdict_count"] = meta.get("wall_clock_verdict_count", 0) + len(verdicts)
        meta["reproducible"] = meta.get("reproducible", True) and not verdicts

    def _strike_settled(self, key):
        kind, chain_id, step, _ = key.split(":")
        d = self.drivers.get(int(chain_id))
        if d is None:
            return True
        if kind == "detail":
            return not d.detail_pending and d.record.detail is not None and d.record.detail.get("step") == int(step)
        if kind == "verify":
            return not d.verify_pending and d.record.verified is not None and d.record.verified.get("step") == int(step)
        return int(step) < d.chain.step

    def view(self):
        """A plain snapshot for the progress display."""
        now = time.monotonic()
        chains = []
        for d in self.drivers.values():
            c = d.chain
            chains.append({
                "chain_id": d.chain_id, "step": c.step, "budget": d.record.budget,
                "best": c.best_objective, "current": c.current_objective,
                "accept_rate": d.accept_rate, "counts": dict(c.counts), "done": c.done,
                "in_flight": d.in_flight,
            })
        workers = {w: None for w in self.transport.workers}
        for d, task, w, _, t_mono in self.inflight.values():
            age = now - t_mono
            workers[w] = max(age, workers[w] or 0.0)
        elapsed_run = now - self.t0
        remaining = sum(max(0, ch["budget"] - ch["step"]) for ch in chains if not ch["done"])
        consumed_run = sum(ch["step"] for ch in chains) - self.steps_at_start
        rate = self.finished_this_run / elapsed_run if elapsed_run > 0 else 0.0
        step_rate = consumed_run / elapsed_run if elapsed_run > 0 else 0.0
        return {
            "chains": chains, "workers": workers, "throughput": rate, "elapsed": self.elapsed(),
            "eta": remaining / step_rate if step_rate > 0 else math.inf, "evaluations": self.finished_this_run,
            "message": self.message,
        }


def build_drivers(config, state, settings=None):
    """One :class:`ChainDriver` per chain of ``config``, resumed from ``state`` where it has a chain state.

    Parameters
    ----------
    config : CampaignConfig
    state : CampaignState
        Its chain records are reused (and their budgets updated to ``config``).
    settings : ChainSettings, optional
        Built from ``config`` when not given.
    """
    from campaign.search.chain import HillClimberChain
    from campaign.service.config import chain_settings

    s = chain_settings(config) if settings is None else settings
    cb = config.data["circuit_breaker"]
    stopping = s.stopping
    if cb["enabled"]:  # first, so that its reason wins when it fires with another rule
        stopping = CircuitBreaker(cb["window"], cb["max_failure_fraction"]) | stopping
    drivers = []
    for spec, rec in zip(config.chain_specs(), state.chains):
        space = s.spaces[spec.scene]
        if rec.state is None:
            chain = HillClimberChain(spec.chain_id, config.seed, space, s.mutation, s.initial[spec.scene],
                                     stopping, s.restart)
        else:
            chain = HillClimberChain.from_state_dict(rec.state, space, s.mutation, stopping, s.restart)
        rec.budget = int(s.stopping.step_limit)
        driver = ChainDriver(chain, rec)
        driver.history_keep = cb["window"] if cb["enabled"] else 0
        driver.verify_subcell = int(config.data["evaluation"].get("verify_subcell", 0))
        chain.await_anchor = config.data["evaluation"].get("screen_margin") is not None
        drivers.append(driver)
    if getattr(s, "portfolio", None) is not None:
        from campaign.search.portfolio import PortfolioGroups

        groups = PortfolioGroups(s.portfolio, [((r.scene, r.target), d.chain) for r, d in zip(state.chains, drivers)])
        for d in drivers:
            d.portfolio = groups
        groups.advance()  # a resumed campaign may stop exactly at a checkpoint
    return drivers
