"""Contact strategy of load stepping: nested Uzawa augmentations, anti-chattering, onset and lift-off location.

:class:`ContactStepping` plugs into the one increment loop of every analysis,
:func:`solver.stepping.loop.step_loads` (nominal levels k/n are never stepped over, the
secant predictor, halving cut-backs, doubling regrowth capped at 1/n, the increment
cap and the deadline), so that an analysis whose discs are never touched follows
bitwise the same path as one without contact. On top of it, per increment:

1. **Augmentations** (nested Uzawa). Newton converges with fixed multipliers; then
   lam <- <lam - eps g>+ (and the friction return-mapping update). The increment is
   converged when the residual is below tolerance, the largest penetration and the
   largest elastic slip of a sticking point are below ``penetration_tol`` and the
   multipliers' nodal forces changed by less than ``multiplier_tol`` of their value.
   ``max_augmentations`` reached -> ``contact_not_converged``.
2. **Anti-chattering.** Newton freezes the active set (and stick/slip flags) after
   ``freeze_after`` iterations. A frozen solve is re-checked at convergence; if a flag
   is wrong beyond the tolerance band the increment is solved once more unfrozen, and
   if that again ends frozen and wrong the increment fails with ``contact_chattering``
   (and is cut back like any failure).
3. **Onset location.** When a disc that was open at the start of an increment is
   touched at its end and the increment is longer than ``onset_tol`` of a nominal
   one, the increment is redone up to the estimated touching load: the disc's gap at
   the start and at the linear (first Newton step) predictor of the end are
   interpolated. A retry goes at most 80 % of the way to the least load at which the
   new contact was seen, so it either shrinks that bracket by 20 % or advances the
   level by at least an onset step. The kink of the path is then resolved to
   ``onset_tol / n``, after which nominal steps resume. A **lift-off** (a disc touched
   at the start of an increment and open at its end) is located the same way; its
   load is estimated by extrapolating the disc's contact force over the last two
   levels to zero.
   The first touch of two members of the continuum (self-contact) is located the
   same way, from the gaps of the pairs that act at the end of the increment.
4. **Tunnelling and grazes.** A disc smaller than one increment's motion can pass
   through the boundary, and a contact can open and close between two levels; both
   leave every gap positive at the end. Each converged increment is swept (boundary
   and discs moving linearly from start to end): a disc centre that crossed an edge,
   or a penetration beyond the tolerance during the sweep, counts as a touch located
   at the swept touching time; within an onset-sized step it is a cut-back. The same
   holds for a boundary node that went into an edge of another member deeper than the
   tolerance and out again (:meth:`solver.contact.self_contact.SelfContactTerm.swept`). A
   self-contact search still short of the motion after ``_SelfHooks.MAX_MISSED``
   redos cuts the increment back.

State (multipliers, anchors, frozen flags) is snapshot before each increment and
restored on every retry. Normal multipliers are warm-started from the previous levels
(extrapolated along the secant of the last two where a pair was active at both).
"""

from __future__ import annotations

import time

import numpy as np

from ..contact._disc_kernels import FROZEN_OFF
from ..contact.discs import empty_level
from ..inputs.result import Status
from ..mechanics.linsolve import SingularSystem, solve
from ..mechanics.newton import IncrementFailed, evaluate, tangent_matrix
from .loop import NewtonOnly

#: Unfrozen re-solves allowed per increment before the active set counts as chattering.
MAX_RECHECKS = 1
#: Onset search: a retry goes at most this fraction of the way to the first touched load.
ONSET_SAFEGUARD = 0.8


class ContactStepping(NewtonOnly):
    """Strategy of :func:`solver.stepping.loop.step_loads` for a system with a contact term.

    ``run.system.contact`` is a :class:`solver.contact.discs.ContactTerm`. After the loop,
    :attr:`history` holds one :class:`~solver.inputs.result.ContactLevel` per converged
    level, level 0 included.
    """

    def begin(self, run):
        system = run.system
        self.term = term = system.contact
        t0 = time.perf_counter()
        term.bind(system.layout, system.timings)
        setup = term.setup_time + time.perf_counter() - t0
        _charge(system, setup)
        system.timings["contact_setup"] = system.timings.get("contact_setup", 0.0) + setup
        self.onset_step = run.scene.contact.onset_tol / run.n
        self.state = term.initial_state()
        self.saved = None  # the state at the start of the increment, restored on every retry
        self.history = [empty_level(len(term.discs))]
        self.multipliers = [self.state.lam_n.copy(), self.state.lam_n.copy()]  # at the last two levels
        # onset_hi: least load with a change of the active set (a new contact or a lift-off);
        # onset_discs / release_discs: the discs that touched / let go there.
        # onset_self / release_self: the change at onset_hi is a contact of two members
        # that starts (away from every other) or that ends.
        self.onset_hi, self.onset_discs, self.release_discs = None, None, None
        self.onset_self = self.release_self = False
        self.record = self.touched = self.released = None  # of the increment under review
        self.touched_self = self.released_self = False
        self.selfc = _SelfHooks(system)

    def limit(self, level, target):
        return target if self.onset_hi is None else min(target, self.onset_hi)

    def solve(self, run, u, level, guess, target, factors):
        self.factors = factors  # the loop's converged levels (the lift-off estimate reads them)
        self.saved = self.state.copy()
        guess = self.selfc.start(u, guess)
        self.state.lam_n = _extrapolated_multipliers(factors, self.multipliers, target)
        try:
            u_new = _solve_increment(run, self.term, u, level, guess, target, self.state)
            self.selfc.check(u, u_new)
            return u_new
        except IncrementFailed:
            self.state = self.saved
            self.selfc.restore()
            raise

    def review(self, run, u, u_new, level, target, step):
        """Widen the broad phase, locate a contact onset or lift-off, or catch a disc passing through."""
        system, term, saved = run.system, self.term, self.saved
        t1 = time.perf_counter()
        missed = self.selfc.missed(u, u_new)
        if missed is not None:
            # The self-contact search was short of the motion: search at both ends, redo;
            # still short after MAX_MISSED redos: cut the increment back.
            self.state = saved
            _charge(system, time.perf_counter() - t1)
            if missed:
                return step
            raise IncrementFailed(Status.CONTACT_NOT_CONVERGED, "the self-contact search missed a pair "
                                  f"{_SelfHooks.MAX_MISSED} times in one increment")
        if term.outside_bound(u_new):
            self.selfc.restore()
            # The broad phase assumed less motion than happened: take every pair, redo.
            self.state, where = term.widen(saved)
            self.multipliers = [_moved(lam, where, term.npairs) for lam in self.multipliers]
            _charge(system, time.perf_counter() - t1)
            return step
        self.record = term.level_record(self.state)
        self.touched = touched = self.record.active & ~self.history[-1].active
        self.released = released = self.history[-1].active & ~self.record.active
        touched_self, released_self = self.selfc.changes()
        self.touched_self, self.released_self = touched_self, released_self
        swept = term.swept(u, u_new, level, target, self.record.active)
        tunnelled = np.isfinite(swept)
        swept_self = self.selfc.swept(u, u_new)
        long_step = target - level > self.onset_step * (1.0 + 1e-9)
        if (tunnelled.any() or np.isfinite(swept_self)) and not long_step:
            # The sweep met a disc or a member within an onset-sized step that the end state hides.
            self.state = saved
            self.selfc.restore()
            _charge(system, time.perf_counter() - t1)
            what = "a disc passed through the boundary" if tunnelled.any() else \
                "a member passed into another and out within one increment"
            raise IncrementFailed(Status.CONTACT_NOT_CONVERGED, what)
        if (touched.any() or released.any() or tunnelled.any() or touched_self or released_self
                or np.isfinite(swept_self)) and long_step:
            # Contact starts or ends inside this increment: redo it up to (about) the change.
            fraction = 1.0
            if touched.any():
                fraction = _onset_fraction(system, term, u, level, target, saved, touched)
            if released.any():
                fraction = min(fraction, _release_fraction(self.factors, self.history, target, released))
            if tunnelled.any():
                fraction = min(fraction, float(swept.min()))
            if touched_self:
                fraction = min(fraction, self.selfc.onset_fraction(term, u, target, saved))
            if released_self:  # no force history per contact region: bisect the bracket
                fraction = min(fraction, 0.5)
            fraction = min(fraction, swept_self)
            # Safeguard: a retry that touches again shrinks [level, onset_hi] by >= 20 %;
            # one that does not advances the level by at least an onset step.
            fraction = min(fraction, ONSET_SAFEGUARD)
            self.onset_hi, self.onset_discs, self.release_discs = target, touched | tunnelled, released
            self.onset_self, self.release_self = touched_self, released_self
            self.state = saved
            self.selfc.restore()
            _charge(system, time.perf_counter() - t1)
            return max(fraction * (target - level), self.onset_step)
        _charge(system, time.perf_counter() - t1)
        return None

    def accept(self, run, u, level, step):
        changed = self.touched.any() or self.released.any() or self.touched_self or self.released_self
        located = changed and self.onset_hi is not None
        if changed or (self.onset_hi is not None and level >= self.onset_hi):
            self.onset_hi = None  # the change is located (or passed without one)
        self.term.commit(self.state)
        self.selfc.accept(u)
        self.history.append(self.record)
        self.multipliers = [self.multipliers[-1], self.state.lam_n.copy()]
        if located:  # the short step was for the kink only: resume nominal steps
            return 1.0 / run.n
        if self.onset_hi is not None:  # unchanged below a known change: aim at it again
            t2 = time.perf_counter()
            fraction = 0.5
            if self.onset_discs.any():
                fraction = _onset_fraction(
                    run.system, self.term, u, level, self.onset_hi, self.state.copy(), self.onset_discs
                )
            if self.release_discs.any():
                fraction = min(fraction, _release_fraction(self.factors, self.history, self.onset_hi,
                                                           self.release_discs))
            if self.onset_self:
                fraction = min(fraction, self.selfc.onset_fraction(self.term, u, self.onset_hi, self.state.copy()))
            _charge(run.system, time.perf_counter() - t2)
            return max(min(fraction, ONSET_SAFEGUARD) * (self.onset_hi - level), self.onset_step)
        return min(2.0 * step, 1.0 / run.n)


    def discard(self):
        self.state = self.saved
        self.selfc.restore()

    def changed(self, k):
        history = self.history
        return len(history) >= 1 - k and bool(np.any(history[k].active != history[k - 1].active))


def _solve_increment(run, term, u, level, guess, target, state):
    """Augmentation loop of one increment from ``u`` at ``level`` (Newton starts at ``guess``).

    Returns the converged displacement.

    Raises
    ------
    IncrementFailed
        From Newton, or with ``contact_not_converged`` / ``contact_chattering``.
    """
    settings = run.scene.contact
    start, rechecks, report = guess, 0, None
    system = run.system
    selfc = system.self_contact
    for _ in range(settings.max_augmentations):
        term.prepare(state, target)
        if selfc is not None:
            selfc.prepare(system.self_state)
        u_new = run.newton(start, target, state, fallback=u)
        t0 = time.perf_counter()
        flips = term.recheck(u_new, state)
        if selfc is not None:
            flips += selfc.recheck(u_new, system.self_state)
        if flips:
            _charge(run.system, time.perf_counter() - t0)
            rechecks += 1
            if rechecks > MAX_RECHECKS:
                raise IncrementFailed(
                    Status.CONTACT_CHATTERING,
                    f"the contact active set still flipped at {flips} point(s) after freezing",
                )
            start = u_new
            continue
        report = term.augment(u_new, state, run.tol, start=(u, level))
        run.system.augmentations += 1
        if selfc is not None:
            report_self = selfc.augment(u_new, system.self_state, run.tol)
            report.converged = report.converged and report_self.converged
            report.penetration = max(report.penetration, report_self.penetration)
            report.change = max(report.change, report_self.change)
        _charge(run.system, time.perf_counter() - t0)
        if report.converged:
            return u_new
        start = u_new
        if run.system.now() > run.deadline:
            raise IncrementFailed(Status.TIMEOUT, "the analysis deadline passed")
    detail = "" if report is None else (
        f" (penetration {report.penetration:.3g} mm, multiplier change {report.change:.3g})"
    )
    raise IncrementFailed(
        Status.CONTACT_NOT_CONVERGED,
        f"contact augmentations did not converge in {settings.max_augmentations}{detail}",
    )


def _onset_fraction(system, term, u0, level, target, saved, touched):
    """Fraction of the increment at which the first of the ``touched`` discs closes its gap.

    The gap of each disc at the start of the increment and at the linear predictor of
    its end (the first Newton step from ``u0``, taken with the contact state of the
    start, with these discs held open) are interpolated linearly. Returns 0.5 when the
    predictor does not close the gap.
    """
    g0 = term.disc_gaps(u0, level)[touched]
    state = saved.copy()
    term.prepare(state, target)
    # The predictor is the path without these discs (a moving disc would already push).
    state.mode[np.isin(term.pair_disc, np.flatnonzero(touched))] = FROZEN_OFF
    current = evaluate(system, u0, target, state)
    if not current.admissible:
        return 0.5
    try:
        du_free = solve(tangent_matrix(system, current), -current.residual, term.symmetric, system.ordering)
    except SingularSystem:
        return 0.5
    du = np.zeros_like(u0)
    du[system.layout.free] = du_free
    g1 = term.disc_gaps(u0 + du, target)[touched]
    closing = g1 < 0.0
    if not np.any(closing):
        return 0.5
    open_gap = np.maximum(g0[closing], 0.0)
    return float(np.min(open_gap / (open_gap - g1[closing])))


def _release_fraction(factors, history, target, released):
    """Fraction of the increment from the last level to ``target`` at which the first of the
    ``released`` discs lets go.

    The magnitude of each disc's contact force at the last two levels is extrapolated
    linearly in the load factor to zero. Returns 0.5 where that says nothing (one
    level only, or a force that did not decrease).
    """
    if len(factors) < 2:
        return 0.5
    f1 = np.linalg.norm(history[-1].force[released], axis=1)
    f0 = np.linalg.norm(history[-2].force[released], axis=1)
    falling = (f0 > f1) & (f1 > 0.0)
    if not np.any(falling):
        return 0.5
    span = factors[-1] - factors[-2]
    zero = factors[-1] + f1[falling] * span / (f0[falling] - f1[falling])  # load at zero force
    return float(np.clip(np.min(zero - factors[-1]) / (target - factors[-1]), 0.0, 1.0))


def _extrapolated_multipliers(factors, multipliers, target):
    """Warm start: normal multipliers extrapolated from the last two levels.

    Where a pair was active at both levels its pressure is extended along the secant
    (so a contact force growing with the load needs no extra augmentation), else the
    last level's value is kept; never negative.
    """
    previous, last = multipliers
    if len(factors) < 2:
        return last.copy()
    slope = (target - factors[-1]) / (factors[-1] - factors[-2])
    both = (previous > 0.0) & (last > 0.0)
    return np.where(both, np.maximum(last + slope * (last - previous), 0.0), last)


def _moved(values, where, size):
    """Per-pair values carried over to a widened pair set."""
    out = np.zeros(size)
    out[where] = values
    return out


def _charge(system, seconds):
    system.timings["contact"] += seconds


class _SelfHooks:
    """What the load stepping does for the self-contact term (all no-ops without one).

    Per increment: search the pairs near the boundary at its start and at the
    predictor (:meth:`start`); after convergence reject a boundary that crosses itself
    (:meth:`check`) and redo the increment with the pairs of both ends when the end
    state has a pair the search missed (:meth:`missed`); restore the snapshot on every
    retry; on acceptance move the slip anchors and record the level (:meth:`accept`).
    """

    #: Redos of one increment because the search missed a pair, before it is cut back.
    MAX_MISSED = 3

    def __init__(self, system):
        self.system, self.term = system, system.self_contact
        self.saved, self.redos, self.new_keys = None, 0, None
        if self.term is None:
            return
        self.term.bind(system.layout, system.timings)
        system.self_state = self.term.initial_state()
        u0 = np.zeros(system.layout.ndof)
        self.term.history = [self.term.level_record(system.self_state, u0)]
        self.term.crossing_history = [self.term.crossings(u0)]
        self.widen, self.crossing = None, 0

    def start(self, u, guess):
        """Search the pairs of the increment; returns the predictor, shortened so that
        it carries no member deep into another."""
        if self.term is None:
            return guess
        self.saved = self.system.self_state.copy()
        state = self.system.self_state
        if self.widen is None:
            state = self.term.search(state, u, guess)
        else:  # a redo: the pairs at the end state out to the depth the missed check looks
            state = self.term.search(state, u, self.widen, radius=max(self.term.depth, self.term.delta))
        self.system.self_state = state
        alpha = self.term.step_limit(u, guess - u, state)
        return guess if alpha >= 1.0 else u + alpha * (guess - u)

    def restore(self):
        if self.term is not None and self.saved is not None:
            self.system.self_state = self.saved

    def check(self, u0, u1):
        """Fail the increment if its end state crosses itself beyond the tolerance, or a
        boundary loop turned inside out."""
        if self.term is None:
            return
        inverted = self.term.inverted_loops(u1)
        if inverted:
            raise IncrementFailed(Status.CONTACT_NOT_CONVERGED,
                                  f"{inverted} boundary loop(s) of the deformed part turned inside out")
        crossing = self.crossing = self.term.crossings(u1)
        if crossing and not (self.redos < self.MAX_MISSED and self.term.missed(u1, self.system.self_state)):
            raise IncrementFailed(
                Status.CONTACT_NOT_CONVERGED,
                f"the deformed boundary crosses itself ({crossing} pair(s) of edges) despite self-contact",
            )

    def missed(self, u0, u1):
        """None when the search found every pair that acts at ``u1``; else True (redo the
        increment with the pairs of both ends) or, after ``MAX_MISSED`` redos, False
        (cut it back)."""
        if self.term is None or not self.term.missed(u1, self.system.self_state):
            self.widen = None
            return None
        self.redos += 1
        self.restore()
        if self.redos > self.MAX_MISSED:
            self.widen, self.redos = None, 0
            return False
        self.widen = u1
        return True

    def swept(self, u0, u1):
        """Entry fraction of a member into another that the end state hides (inf: none)."""
        if self.term is None:
            return np.inf
        return self.term.swept(u0, u1, self.system.self_state, self.term.history[-1].touching)

    def changes(self):
        """(a contact of members starts, one ends) within the increment under review
        (:meth:`solver.contact.self_contact.SelfContactTerm.contact_changes`)."""
        if self.term is None:
            self.new_keys = None
            return False, False
        self.new_keys, lifted = self.term.contact_changes(self.term.history[-1].touching, self.system.self_state)
        return bool(len(self.new_keys)), lifted

    def onset_fraction(self, disc_term, u0, target, disc_state):
        """Fraction of the increment from ``u0`` to ``target`` at which the first of the pairs
        that act at its end closes its gap (as :func:`_onset_fraction` does for discs).

        The gaps at the start and at the linear predictor of the end (one Newton step from
        ``u0``, every self-contact pair held open) are interpolated; 0.5 when that says
        nothing. The pairs are those of the current state's last evaluation.
        """
        system, state = self.system, self.system.self_state
        last = state.last
        if last is None or not np.any(last.active):
            return 0.5
        keys = state.keys[last.active]
        if self.new_keys is not None and len(self.new_keys):  # the contacts that start, not those going on
            keys = self.new_keys
        held = state.copy()
        held.mode[:] = FROZEN_OFF
        disc_term.prepare(disc_state, target)
        system.self_state = held
        try:
            current = evaluate(system, u0, target, disc_state)
            if not current.admissible:
                return 0.5
            du_free = solve(tangent_matrix(system, current), -current.residual, disc_term.symmetric, system.ordering)
        except SingularSystem:
            return 0.5
        finally:
            system.self_state = state
        du = np.zeros_like(u0)
        du[system.layout.free] = du_free
        g0, g1 = self.term.gaps(u0, keys), self.term.gaps(u0 + du, keys)
        closing = g1 < 0.0
        if not np.any(closing):
            return 0.5
        open_gap = np.maximum(g0[closing], 0.0)
        return float(np.min(open_gap / (open_gap - g1[closing])))

    def accept(self, u):
        if self.term is None:
            return
        self.redos, self.widen = 0, None
        self.term.commit(self.system.self_state)
        self.term.history.append(self.term.level_record(self.system.self_state, u))
        self.term.crossing_history.append(self.crossing)
