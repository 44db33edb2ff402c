"""Load stepping with contact: nested Uzawa augmentations, anti-chattering, onset location.

The increment logic mirrors :func:`solver.analysis._step_loads` exactly (nominal levels
k/n are never stepped over, the same secant predictor, halving cut-backs, doubling
regrowth capped at 1/n, the increment cap and the deadline), so that an analysis whose discs are never touched
follows bitwise the same path as one without contact. On top of it, per increment:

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
   interpolated, safeguarded so that every retry shrinks the bracket between the last
   open level and the first touched load by at least 20 %. The kink of the path is
   then resolved to ``onset_tol / n``.
4. **Tunnelling.** A disc smaller than one increment's motion can pass through the
   boundary and leave every gap positive. Each converged increment is swept (boundary
   and discs moving linearly from start to end); a disc centre that crossed an edge
   counts as a touch, located at the swept touching time; within an onset-sized
   step it is a cut-back.

State (multipliers, anchors, frozen flags) is snapshot before each increment and
restored on every retry. Multipliers are warm-started from the previous level.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ._contact_kernels import FROZEN_OFF
from .analysis import _extrapolated
from .contact import empty_level
from .linsolve import SingularSystem, solve
from .newton import IncrementFailed, evaluate, newton
from .result import Status

#: Unfrozen re-solves allowed per increment before the active set counts as chattering.
MAX_RECHECKS = 1
#: Onset search: a retry lands between these fractions of the remaining bracket.
ONSET_SAFEGUARD = 0.2
DEBUG = False


def step_loads_with_contact(system, scene, deadline):
    """Increment the load from 0 to 1 with contact.

    Parameters
    ----------
    system : solver.newton.System
        ``system.contact`` is a :class:`solver.contact.ContactTerm`.
    scene : Scene
    deadline : float
        ``time.monotonic()`` value after which the analysis stops.

    Returns
    -------
    factors : list of float
        Converged load factors, 0 first.
    displacements : list of ndarray (ndof,)
    status : Status
    reason : str
    iterations : int
        Newton iterations, all increments and retries.
    history : list of ContactLevel
        One per converged level, level 0 included.
    """
    term = system.contact
    t0 = time.perf_counter()
    term.bind(system.layout, system.timings)
    setup = term.setup_time + time.perf_counter() - t0
    _charge(system, setup)
    system.timings["contact_setup"] = system.timings.get("contact_setup", 0.0) + setup
    n = scene.fidelity.load_steps
    tol = scene.fidelity.residual_tol * max(np.linalg.norm(system.f_ext), 1.0)
    onset_step = scene.contact.onset_tol / n
    u = np.zeros(system.layout.ndof)
    state = term.initial_state()
    factors, displacements = [0.0], [u.copy()]
    history = [empty_level(len(term.discs))]
    counter = [0]

    def stop(status, why):
        return factors, displacements, status, f"stopped at load fraction {level:.4g}: {why}", counter[0], history

    step, cuts, increments = 1.0 / n, 0, 0
    level, onset_hi = 0.0, None  # onset_hi: smallest load at which a new contact was seen
    while level < 1.0 - 1e-12:
        increments += 1
        if increments > scene.limits.max_increments:
            return stop(Status.NOT_CONVERGED, "increment cap")
        target = min(level + step, math.floor(level * n + 1e-9) / n + 1.0 / n, 1.0)
        if onset_hi is not None:
            target = min(target, onset_hi)
        guess = _extrapolated(factors, displacements, target)
        saved = state.copy()
        try:
            u_new = _solve_increment(system, term, u, guess, target, state, tol, scene, deadline, counter)
        except IncrementFailed as failure:
            state = saved
            if DEBUG:
                print("fail", level, target, failure.status, failure.reason)
            if failure.status is Status.TIMEOUT:
                return stop(Status.TIMEOUT, failure.reason)
            cuts += 1
            if cuts > scene.limits.max_cutbacks:
                return stop(failure.status, failure.reason)
            step = (target - level) / 2.0
            continue
        t1 = time.perf_counter()
        if term.outside_bound(u_new):
            # The broad phase assumed less motion than happened: take every pair, redo.
            state = term.widen(saved)
            _charge(system, time.perf_counter() - t1)
            continue
        record = term.level_record(state)
        touched = record.active & ~history[-1].active
        swept = term.tunnelled(u, u_new, level, target)
        tunnelled = np.isfinite(swept)
        long_step = target - level > onset_step * (1.0 + 1e-9)
        if tunnelled.any() and not long_step:
            # A disc went through the boundary within an onset-sized step: cut back.
            state = saved
            _charge(system, time.perf_counter() - t1)
            cuts += 1
            if cuts > scene.limits.max_cutbacks:
                return stop(Status.CONTACT_NOT_CONVERGED, "a disc passed through the boundary")
            step = (target - level) / 2.0
            continue
        if (touched.any() or tunnelled.any()) and long_step:
            # Contact starts inside this increment: redo it up to (about) the touch.
            fraction = 1.0
            if touched.any():
                fraction = _onset_fraction(system, term, u, level, target, saved, touched)
            if tunnelled.any():
                fraction = min(fraction, float(swept.min()))
            # Safeguard: every retry shrinks the bracket [level, onset_hi] by >= 20 %.
            fraction = min(max(fraction, ONSET_SAFEGUARD), 1.0 - ONSET_SAFEGUARD)
            onset_hi = target
            state = saved
            step = max(fraction * (target - level), onset_step)
            _charge(system, time.perf_counter() - t1)
            continue
        _charge(system, time.perf_counter() - t1)
        if touched.any() or (onset_hi is not None and target >= onset_hi):
            onset_hi = None  # the onset is located (or passed without a new contact)
        level = target
        u = u_new
        factors.append(level)
        displacements.append(u.copy())
        history.append(record)
        cuts = 0
        step = min(2.0 * step, 1.0 / n)
    return factors, displacements, Status.CONVERGED, "", counter[0], history


def _solve_increment(system, term, u, guess, target, state, tol, scene, deadline, counter):
    """Augmentation loop of one increment from ``u`` (Newton starts at ``guess``).

    Returns the converged displacement.

    Raises
    ------
    IncrementFailed
        From Newton, or with ``contact_not_converged`` / ``contact_chattering``.
    """
    settings = scene.contact
    start, rechecks, report = guess, 0, None
    for _ in range(settings.max_augmentations):
        term.prepare(state, target)
        u_new = newton(
            system, start, target, state, tol, scene.fidelity.max_newton_iterations, deadline, counter,
            fallback=u,
        )[0]
        t0 = time.perf_counter()
        flips = term.recheck(u_new, state)
        if flips:
            _charge(system, time.perf_counter() - t0)
            rechecks += 1
            if rechecks > MAX_RECHECKS:
                raise IncrementFailed(
                    Status.CONTACT_CHATTERING,
                    f"the contact active set still flipped at {flips} point(s) after freezing",
                )
            start = u_new
            continue
        report = term.augment(u_new, state, tol)
        _charge(system, time.perf_counter() - t0)
        if report.converged:
            return u_new
        start = u_new
        if time.monotonic() > deadline:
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
        du_free = solve(system.layout.matrix(current.data), -current.residual, term.symmetric)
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


def _charge(system, seconds):
    system.timings["contact"] += seconds
