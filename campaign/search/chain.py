"""A deterministic random-mutation hill climber as a pure ask/tell object.

The chain knows nothing of MPI, files or the clock. A driver asks it for
candidates (:meth:`HillClimberChain.propose`), evaluates them anywhere, in any
order, and tells it the outcomes (:meth:`HillClimberChain.tell`). The trajectory
is the same for any number of candidates in flight:

* the candidate of step t is mutate(current design, rng(seed, chain, t)), where
  rng(seed, chain, t) is seeded by ``SeedSequence(seed, spawn_key=(chain, t))``,
  so it does not depend on when, where or how often it is drawn;
* outcomes are consumed strictly in step order; when step t changes the current
  design, every proposal for a later step was mutated from the old design and
  is discarded, to be proposed again from the new one.

So a consumed step t was always mutated from the current design after step
t - 1, exactly as with one candidate at a time (docs/synthesis.md section 5).

Step 0 evaluates the initial design itself; after a restart the re-drawn design
is evaluated unmutated in the same way. Such a step is the *anchor* of its
epoch: its objective becomes the current objective whatever it is (+inf when
rejected, so that any scored candidate improves on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from solver.inputs.design import Design

from campaign.search.mutation import adapted_scale, mutate
from campaign.search.objective import CONVERGED, NON_FINITE

#: Version of :meth:`HillClimberChain.state_dict`'s layout.
STATE_VERSION = 1

#: Columns of :attr:`HillClimberChain.history`.
HISTORY_COLUMNS = ("step", "status", "objective", "current_objective", "best_objective", "accepted", "epoch")


@dataclass(frozen=True)
class Candidate:
    """A design to evaluate for one step of one chain.

    Attributes
    ----------
    chain_id, step : int
    design : Design
    parent : int
        Step at which the design it was mutated from became current (its own
        step for an unmutated anchor). Identifies the proposal: a step proposed
        again after a discard has a different parent.
    kind : str
        ``"initial"``, ``"restart"`` (unmutated anchors) or ``"mutation"``.
    threshold : float
        The objective it must beat to be accepted: the current design's when it was
        proposed (+inf for anchors). Pending proposals are discarded whenever the current
        design changes, so it is also the one the outcome is compared with.
    """

    chain_id: int
    step: int
    design: Design
    parent: int | None = None
    kind: str = "mutation"
    threshold: float = math.inf

    def evaluation(self, status, objective=None, terms=None, extra=None):
        """The :class:`Evaluation` of this candidate (copies chain id, step, parent)."""
        return Evaluation(self.chain_id, self.step, str(getattr(status, "value", status)), objective, terms,
                          {} if extra is None else dict(extra), self.parent)


@dataclass(frozen=True)
class Evaluation:
    """Outcome of one candidate.

    Attributes
    ----------
    chain_id, step : int
    status : str
        ``"converged"`` means scored; anything else is a rejection counted by
        status. A ``"converged"`` outcome without a finite objective is counted
        as ``"non_finite"``.
    objective : float or None
    terms : dict or None
        Objective terms (e.g. ``ObjectiveTerms.as_dict()``), kept for the
        current and best designs.
    extra : dict
        Anything else the driver wants to store; ignored by the chain.
    parent : int or None
        ``Candidate.parent``; when given, outcomes of superseded proposals are
        recognised and ignored. When None the driver must drop them itself.
    load_scale : float
        The objective scores the design at this fraction of its load (the best
        prefix of its traced path, ``objective.best_prefix``): a design the chain
        keeps is kept with its load scaled by it.
    """

    chain_id: int
    step: int
    status: str
    objective: float | None = None
    terms: dict | None = None
    extra: dict = field(default_factory=dict)
    parent: int | None = None
    load_scale: float = 1.0

    def scored_design(self, design):
        """``design`` at the load this outcome scored it at."""
        if self.load_scale == 1.0:
            return design
        return Design(design.masks, float(design.load) * float(self.load_scale))


@dataclass(frozen=True)
class TellReport:
    """What :meth:`HillClimberChain.tell` did.

    Attributes
    ----------
    consumed : tuple of int
        Steps whose outcomes entered the trajectory, in order.
    discarded : tuple of int
        Proposed steps invalidated because the current design changed (or the
        chain stopped); their outcomes, if any arrive, are not used. They are
        proposed again from the new design.
    ignored : tuple of int
        Steps of outcomes that matched no pending proposal (superseded,
        duplicate or already consumed).
    """

    consumed: tuple = ()
    discarded: tuple = ()
    ignored: tuple = ()


class HillClimberChain:
    """One hill-climber chain.

    Parameters
    ----------
    chain_id : int
        >= 0; part of every random stream's key.
    campaign_seed : int
        >= 0.
    space : DesignSpace
    mutation : MutationSettings
    initial_design : Design
        Must lie inside ``space``.
    stopping : StoppingRule, optional
        Without one the chain never stops by itself.
    restart : RestartPolicy, optional
        Without one the chain never restarts.

    Attributes
    ----------
    step : int
        Consumed steps; the next step to consume.
    current_design : Design
        Parent of new proposals.
    current_objective : float
        Its objective (+inf while not scored).
    current_terms : dict or None
    best_design : Design or None
        Lowest-objective scored candidate (None before any).
    best_objective : float
    best_step : int
        Step where the best was found (-1 before any).
    best_terms : dict or None
    counts : dict
        Consumed steps by status.
    restarts : int
    epoch_start : int
        Anchor step of the current epoch.
    epoch_anchor_objective : float
        Objective of that anchor (+inf if rejected or not yet consumed).
    """

    def __init__(self, chain_id, campaign_seed, space, mutation, initial_design, stopping=None, restart=None):
        for name, v in (("chain_id", chain_id), ("campaign_seed", campaign_seed)):
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        space.check(initial_design)
        self.chain_id = int(chain_id)
        self.campaign_seed = int(campaign_seed)
        self.space = space
        self.mutation = mutation
        self.stopping = stopping
        self.restart = restart
        self.initial_design = initial_design
        self._reset_state()

    def _reset_state(self):
        self.step = 0
        self.current_design = self.initial_design
        self.current_origin = 0
        self.current_objective = math.inf
        self.current_terms = None
        self.best_design = None
        self.best_objective = math.inf
        self.best_step = -1
        self.best_terms = None
        self.last_accept_step = -1
        self.counts = {}
        self.restarts = 0
        self.epoch_start = 0
        self.epoch_anchor_objective = math.inf
        self.portfolio_checkpoint = 0  # last portfolio checkpoint decided (campaign.search.portfolio)
        self.migrations = []  # (checkpoint, donor chain) of every migration
        # The 1/5 success rule (mutation.adapt_window): the step scale and the current window.
        self.step_scale, self.window_steps, self.window_accepts = 1.0, 0, 0
        self.hold = None  # propose no step >= hold (a portfolio checkpoint not yet decided)
        #: Propose no mutation while the epoch's anchor is unconsumed, so that every mutation's
        #: threshold is the anchor's known objective whatever the timing (screening needs it).
        self.await_anchor = False
        self._history = {c: [] for c in HISTORY_COLUMNS}
        self._history_start = 0  # step of the first row in _history (earlier ones were forgotten)
        # Not part of the state: in-flight bookkeeping, rebuilt by proposing again.
        self._proposed = 0  # next step to propose
        self._horizon = 0  # one past the highest step ever proposed
        self._pending = {}  # step -> Candidate
        self._buffer = {}  # step -> Evaluation, arrived early

    # -- queries ---------------------------------------------------------------------

    @property
    def done(self):
        """A stopping rule fired."""
        return self.stopping is not None and self.stopping.done(self)

    @property
    def stop_reason(self):
        """The firing rule's reason, or None."""
        return None if self.stopping is None else self.stopping.why(self)

    @property
    def steps_since_improvement(self):
        """Consumed steps after the last accepted one (all of them if none)."""
        return self.step - (self.last_accept_step + 1)

    @property
    def pending_steps(self):
        """Steps proposed and not yet consumed or discarded, ascending."""
        return sorted(self._pending)

    @property
    def history(self):
        """One row per consumed step, as arrays of length ``step - history_start``.

        ``step`` (int), ``status`` (str), ``objective`` (float, NaN when
        rejected), ``current_objective`` and ``best_objective`` after the step
        (+inf while none), ``accepted`` (bool: its objective became the current
        objective), ``epoch`` (restarts before it).
        """
        h = self._history
        return {
            "step": np.array(h["step"], dtype=np.int64),
            "status": np.array(h["status"], dtype=str),
            "objective": np.array(h["objective"], dtype=float),
            "current_objective": np.array(h["current_objective"], dtype=float),
            "best_objective": np.array(h["best_objective"], dtype=float),
            "accepted": np.array(h["accepted"], dtype=bool),
            "epoch": np.array(h["epoch"], dtype=np.int64),
        }

    @property
    def history_start(self):
        """Step of the first row of :attr:`history` (0 unless :meth:`forget_history` dropped rows)."""
        return self._history_start

    def recent_statuses(self, n):
        """Statuses of the last ``n`` consumed steps (fewer early on), oldest first.

        Raises
        ------
        ValueError
            If :meth:`forget_history` kept fewer than ``n`` of them.
        """
        if n <= 0:
            return []
        if n > len(self._history["status"]) and self._history_start > 0:
            raise ValueError(f"chain {self.chain_id}: {n} recent steps asked, {len(self._history['status'])} kept")
        return self._history["status"][-n:]

    def forget_history(self, keep):
        """Drop all but the last ``keep`` rows of :attr:`history` (a caller that stored them).

        Nothing the chain decides on depends on the dropped rows; stopping
        rules that read recent steps (:meth:`recent_statuses`) need ``keep``
        at least their window.
        """
        drop = max(0, len(self._history["step"]) - max(0, int(keep)))
        if drop:
            self._history = {c: v[drop:] for c, v in self._history.items()}
            self._history_start += drop

    def rng(self, step):
        """Generator of the mutation at ``step``: a pure function of (seed, chain, step)."""
        seq = np.random.SeedSequence(self.campaign_seed, spawn_key=(self.chain_id, int(step)))
        return np.random.Generator(np.random.PCG64(seq))

    # -- ask -------------------------------------------------------------------------

    def propose(self, k=1):
        """Candidates for the next ``k`` steps not yet proposed, all from the current design.

        Fewer (possibly none) are returned once the step limit of the stopping
        rule is reached, and none when the chain is done. The first step of an
        epoch (step 0, or the step after a restart) is the current design
        unmutated.
        """
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        if self.done:
            return []
        limit = None if self.stopping is None else self.stopping.step_limit
        if self.hold is not None:
            limit = self.hold if limit is None else min(limit, self.hold)
        if self.await_anchor and self.step <= self.epoch_start:
            limit = self.epoch_start + 1 if limit is None else min(limit, self.epoch_start + 1)
        out = []
        while len(out) < k and (limit is None or self._proposed < limit):
            cand = self._candidate(self._proposed)
            self._pending[cand.step] = cand
            out.append(cand)
            self._proposed += 1
        self._horizon = max(self._horizon, self._proposed)
        return out

    def _candidate(self, s):
        if s == self.epoch_start:
            kind = "initial" if self.restarts == 0 else "restart"
            return Candidate(self.chain_id, s, self.current_design, self.current_origin, kind)
        design = mutate(self.current_design, self.space, self.rng(s), self.mutation.scaled(self.step_scale))
        return Candidate(self.chain_id, s, design, self.current_origin, "mutation", self.current_objective)

    # -- tell ------------------------------------------------------------------------

    def tell(self, evaluations):
        """Buffer outcomes (any order) and consume them in step order.

        Raises
        ------
        ValueError
            For an outcome of another chain or of a step never proposed.
        """
        ignored, consumed, discarded = [], [], []
        for ev in evaluations:
            if ev.chain_id != self.chain_id:
                raise ValueError(f"evaluation of chain {ev.chain_id} told to chain {self.chain_id}")
            if not 0 <= ev.step < self._horizon:
                raise ValueError(f"chain {self.chain_id}: step {ev.step} was never proposed")
            cand = self._pending.get(ev.step)
            if cand is None or ev.step in self._buffer or (ev.parent is not None and ev.parent != cand.parent):
                ignored.append(ev.step)
                continue
            self._buffer[ev.step] = ev
        while not self.done and self.step in self._buffer:
            s = self.step
            changed = self._consume(self._pending.pop(s), self._buffer.pop(s))
            consumed.append(s)
            if self.done:
                discarded += self._discard_after(s)
                break
            if self.restart is not None and self.restart.should_restart(self):
                self._restart()
                changed = True
            if changed:
                discarded += self._discard_after(s)
        return TellReport(tuple(consumed), tuple(discarded), tuple(ignored))

    def _consume(self, cand, ev):
        """Enter one outcome into the state; True if the current design changed."""
        s = cand.step
        status = str(getattr(ev.status, "value", ev.status))
        objective = None
        if status == CONVERGED:
            objective = None if ev.objective is None else float(ev.objective)
            if objective is None or not math.isfinite(objective):
                status, objective = NON_FINITE, None
        self.counts[status] = self.counts.get(status, 0) + 1
        accepted = changed = False
        if objective is not None:
            design = ev.scored_design(cand.design)
            if s == self.epoch_start:
                # The anchor is current already; it only learns its objective (and, scored at a
                # prefix of its path, the load that goes with it).
                accepted = True
                self.epoch_anchor_objective = objective
                # Proposals already drawn from the unscaled anchor are drawn again from it.
                changed = design is not cand.design
                self.current_design = design
            elif objective < self.current_objective:
                accepted = changed = True
                self.current_design = design
                self.current_origin = s
            if accepted:
                self.current_objective = objective
                self.current_terms = None if ev.terms is None else dict(ev.terms)
                self.last_accept_step = s
            # Only an accepted design can be the best: after a portfolio migration the current
            # objective (the donor's) is below the chain's own best, and a step between the two
            # is rejected; it must not become a best the chain never held.
            if accepted and objective < self.best_objective:
                self.best_design, self.best_objective, self.best_step = design, objective, s
                self.best_terms = None if ev.terms is None else dict(ev.terms)
        if cand.kind == "mutation" and self._adapt(accepted):
            changed = True  # the steps changed: later proposals are drawn again with the new ones
        row = (s, status, math.nan if objective is None else objective, self.current_objective,
               self.best_objective, accepted, self.restarts)
        for col, value in zip(HISTORY_COLUMNS, row):
            self._history[col].append(value)
        self.step = s + 1
        return changed

    def _adapt(self, accepted):
        """Count one mutation step in the 1/5 rule's window; True when the step scale changed."""
        window = self.mutation.adapt_window
        if not window:
            return False
        self.window_steps += 1
        self.window_accepts += bool(accepted)
        if self.window_steps < window:
            return False
        scale = adapted_scale(self.step_scale, self.window_accepts, window)
        self.window_steps = self.window_accepts = 0
        changed, self.step_scale = scale != self.step_scale, scale
        return changed

    def _restart(self):
        self.restarts += 1
        self.step_scale, self.window_steps, self.window_accepts = 1.0, 0, 0
        self.current_design = self.restart.draw(
            self.initial_design, self.space, self.campaign_seed, self.chain_id, self.restarts
        )
        self.current_origin = self.epoch_start = self.step
        self.current_objective = self.epoch_anchor_objective = math.inf
        self.current_terms = None

    def adopt(self, design, objective, terms, migration):
        """Continue from another chain's design (a portfolio migration at a checkpoint).

        Only allowed with nothing in flight (the chain is held at the checkpoint). The
        design becomes current with its known objective (same scene and target, so
        re-evaluating it would give the same number); the chain's own best is kept, and
        any later accepted step improves on it. No epoch starts.
        """
        if self._pending:
            raise ValueError(f"chain {self.chain_id}: adopt with steps in flight {sorted(self._pending)}")
        self.current_design = design
        self.current_objective = float(objective)
        self.current_terms = None if terms is None else dict(terms)
        self.current_origin = self.step
        self.migrations.append((int(migration.checkpoint), int(migration.donor)))
        self._proposed = self.step

    def _discard_after(self, s):
        """Drop proposals for steps > s (and their early outcomes); propose again from s + 1."""
        gone = sorted(t for t in self._pending if t > s)
        for t in gone:
            del self._pending[t]
            self._buffer.pop(t, None)
        self._proposed = s + 1
        return gone

    # -- checkpoint ------------------------------------------------------------------

    def state_dict(self):
        """The whole trajectory-determining state as plain scalars, dicts and arrays.

        Pending proposals and early outcomes are not included: after
        :meth:`from_state_dict` they are proposed again, identically.
        """
        empty = np.zeros((0, 5))
        state = {
            "version": STATE_VERSION,
            "chain_id": self.chain_id,
            "campaign_seed": self.campaign_seed,
            "step": self.step,
            "restarts": self.restarts,
            "epoch_start": self.epoch_start,
            "epoch_anchor_objective": self.epoch_anchor_objective,
            "current_origin": self.current_origin,
            "last_accept_step": self.last_accept_step,
            "initial_masks": np.array(self.initial_design.masks),
            "initial_load": self.initial_design.load,
            "current_masks": np.array(self.current_design.masks),
            "current_load": self.current_design.load,
            "current_objective": self.current_objective,
            "current_terms": dict(self.current_terms or {}),
            "best_masks": empty if self.best_design is None else np.array(self.best_design.masks),
            "best_load": 0.0 if self.best_design is None else self.best_design.load,
            "best_objective": self.best_objective,
            "best_step": self.best_step,
            "best_terms": dict(self.best_terms or {}),
            "counts": dict(self.counts),
            "history": self.history,
            **({"history_start": self._history_start} if self._history_start else {}),
            "portfolio_checkpoint": self.portfolio_checkpoint,
            "migrations": np.array(self.migrations, dtype=np.int64).reshape(-1, 2),
        }
        if self.mutation.adapt_window:  # only then: the states (and digests) of other chains are unchanged
            state.update(step_scale=self.step_scale, window_steps=self.window_steps,
                         window_accepts=self.window_accepts)
        return state

    @classmethod
    def from_state_dict(cls, state, space, mutation, stopping=None, restart=None):
        """Rebuild a chain from :meth:`state_dict`; continuing it reproduces the
        uninterrupted trajectory bit for bit (given the same settings)."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"unsupported chain state version {state.get('version')!r}")
        initial = Design(np.asarray(state["initial_masks"], dtype=float), float(state["initial_load"]))
        chain = cls(int(state["chain_id"]), int(state["campaign_seed"]), space, mutation, initial, stopping, restart)
        for key in ("step", "restarts", "epoch_start", "current_origin", "last_accept_step", "best_step"):
            setattr(chain, key, int(state[key]))
        for key in ("epoch_anchor_objective", "current_objective", "best_objective"):
            setattr(chain, key, float(state[key]))
        chain.current_design = Design(np.asarray(state["current_masks"], dtype=float), float(state["current_load"]))
        chain.current_terms = dict(state["current_terms"]) or None
        if chain.best_step >= 0:
            chain.best_design = Design(np.asarray(state["best_masks"], dtype=float), float(state["best_load"]))
            chain.best_terms = dict(state["best_terms"]) or None
        chain.counts = {str(k): int(v) for k, v in state["counts"].items()}
        chain.portfolio_checkpoint = int(state.get("portfolio_checkpoint", 0))
        chain.step_scale = float(state.get("step_scale", 1.0))
        chain.window_steps = int(state.get("window_steps", 0))
        chain.window_accepts = int(state.get("window_accepts", 0))
        chain.migrations = [(int(a), int(b)) for a, b in np.asarray(state.get("migrations", np.zeros((0, 2))),
                                                                      dtype=np.int64).reshape(-1, 2)]
        h = state["history"]
        chain._history = {
            "step": [int(v) for v in h["step"]],
            "status": [v.decode() if isinstance(v, bytes) else str(v) for v in h["status"]],
            "objective": [float(v) for v in h["objective"]],
            "current_objective": [float(v) for v in h["current_objective"]],
            "best_objective": [float(v) for v in h["best_objective"]],
            "accepted": [bool(v) for v in h["accepted"]],
            "epoch": [int(v) for v in h["epoch"]],
        }
        chain._history_start = int(state.get("history_start", 0))
        if chain._history_start + len(chain._history["step"]) != chain.step:
            raise ValueError(f"chain state has {len(chain._history['step'])} history rows from step "
                             f"{chain._history_start} for {chain.step} steps")
        chain._proposed = chain._horizon = chain.step
        return chain
