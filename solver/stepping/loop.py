"""Load stepping: the one increment loop of every analysis, with contact as a strategy.

:func:`step_loads` raises the load factor from 0 to 1. Increments never step over a
nominal level k/n (so the nominal levels are always path points whatever cut-backs
happened in between); Newton starts from the secant predictor of the last two
levels; a failed increment is halved (cut-back), a converged one lets the next grow
back by doubling, capped at 1/n; an increment cap, a cut-back cap, the counted work
budgets of ``scene.limits`` (failed increments, Newton iterations, failures without
progress of the load, failures on an indefinite tangent) and the deadline end the loop
with a status.

How one increment is solved, and what is checked around it, is the strategy's part
(the methods of :class:`NewtonOnly`): :class:`NewtonOnly` solves it by Newton alone,
:class:`solver.stepping.contact_stepping.ContactStepping` adds the contact augmentations,
onset location and sweeps. Both run in this same loop, so an analysis whose discs
are never touched follows bitwise the same path as one without contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..inputs.result import Status
from ..mechanics.newton import IncrementFailed, newton

#: Smallest increment, as a fraction of a nominal one: cut-backs that would go below it
#: stop the analysis (accepted steps that keep halving would otherwise never end).
MIN_INCREMENT = 1e-6


#: The Newton budget of a coarser stepping is that of this many load steps (a coarse step
#: is cut back into several increments, each of which needs its iterations).
BUDGET_MIN_STEPS = 10


class BudgetSpent(IncrementFailed):
    """The analysis used up a counted work budget (``scene.limits``): it fails as ``not_converged``."""

    def __init__(self, reason):
        super().__init__(Status.NOT_CONVERGED, reason)


@dataclass
class LoadRun:
    """What every increment of one analysis shares.

    Attributes
    ----------
    system : solver.mechanics.newton.System
    scene : Scene
    deadline : float
        ``time.monotonic()`` value after which the analysis stops.
    tol : float
        Residual tolerance (N).
    counter : list of int
        ``[Newton iterations so far]``, over all increments and retries.
    """

    system: object
    scene: object
    deadline: float
    tol: float
    counter: list = field(default_factory=lambda: [0])

    @property
    def n(self):
        """Nominal number of load steps."""
        return self.scene.fidelity.load_steps

    def newton(self, start, target, contact_state, fallback):
        """Converged displacement (ndof,) at load factor ``target``; raises IncrementFailed.

        Raises :class:`BudgetSpent` once the analysis has used its Newton budget.
        """
        budget = self.scene.limits.newton_budget_per_step * max(self.n, BUDGET_MIN_STEPS)
        if budget and self.counter[0] >= budget:
            raise BudgetSpent(f"the work budget of {budget} Newton iterations is spent")
        return newton(
            self.system, start, target, contact_state, self.tol, self.scene.fidelity.max_newton_iterations,
            self.deadline, self.counter, fallback=fallback, stall=self.scene.limits.newton_stall,
        )[0]


@dataclass
class LoadPath:
    """Outcome of load stepping.

    Attributes
    ----------
    factors : list of float
        Converged load factors, 0 first.
    displacements : list of ndarray (ndof,)
        Displacement (mm) at each of them.
    status : Status
    reason : str
        Empty only when converged.
    iterations : int
        Newton iterations, all increments and retries.
    history : list of ContactLevel
        One per converged level, level 0 included (empty without contact).
    """

    factors: list
    displacements: list
    status: Status
    reason: str
    iterations: int
    history: list


class NewtonOnly:
    """Strategy without contact: every increment is one Newton solve.

    The methods are the hooks :func:`step_loads` calls; a strategy with more to do
    (contact) overrides them.
    """

    history = ()

    def begin(self, run):
        """Called once before the first increment."""

    def limit(self, level, target):
        """Load factor the increment from ``level`` may reach (at most ``target``)."""
        return target

    def solve(self, run, u, level, guess, target, factors):
        """Converged displacement at ``target``, Newton starting at ``guess``.

        ``u`` is the state at ``level``; ``factors`` the converged levels so far.
        Raises IncrementFailed (the increment is then cut back).
        """
        return run.newton(guess, target, None, fallback=u)

    def review(self, run, u, u_new, level, target, step):
        """Check a converged increment: None accepts it, a number retries with that step.

        Raises IncrementFailed to cut it back like a failed solve.
        """
        return None

    def accept(self, run, u, level, step):
        """The increment to ``level`` (state ``u``) is accepted: return the next step."""
        return min(2.0 * step, 1.0 / run.n)

    def discard(self):
        """The increment just reviewed is not taken after all (the path control retries it)."""

    def changed(self, k):
        """Whether the contact active set changed at converged level ``k`` (-1: the last)."""
        return False


def step_loads(system, scene, deadline, strategy, control=None):
    """Increment the load from 0 to 1 with cut-back and regrowth.

    Parameters
    ----------
    system : solver.mechanics.newton.System
    scene : Scene
    deadline : float
        ``time.monotonic()`` value after which the analysis stops.
    strategy : NewtonOnly or solver.stepping.contact_stepping.ContactStepping
    control : solver.stepping.resolution.TurnControl, optional
        Refines the increments where the traced path turns (after the strategy's review).

    Returns
    -------
    LoadPath
    """
    run = LoadRun(system, scene, deadline, _tolerance(system, scene))
    strategy.begin(run)
    if control is not None:
        control.begin(system, system.contact is None or system.contact.symmetric)
    n = run.n
    u = np.zeros(system.layout.ndof)
    factors, displacements = [0.0], [u.copy()]

    def stop(status, why):
        return LoadPath(factors, displacements, status, _stopped(level, why), run.counter[0], list(strategy.history))

    step, cuts, increments, level = 1.0 / n, 0, 0, 0.0
    stalled, anchor = 0, 0.0  # failures after an accepted increment since the level advanced stall_progress / n
    unstable = 0  # failed increments in which Newton met an indefinite tangent
    while level < 1.0 - 1e-12:
        increments += 1
        if increments > n + scene.limits.max_increments:
            return stop(Status.NOT_CONVERGED, "increment cap")
        target = strategy.limit(level, min(level + step, math.floor(level * n + 1e-9) / n + 1.0 / n, 1.0))
        guess = _extrapolated(factors, displacements, target)
        reversed_before = system.reversed_directions
        try:
            u_new = strategy.solve(run, u, level, guess, target, factors)
            retry = strategy.review(run, u, u_new, level, target, step)
        except IncrementFailed as failure:
            if failure.status is Status.TIMEOUT or isinstance(failure, BudgetSpent):
                return stop(failure.status, failure.reason)
            system.failed_increments += 1
            budget = scene.limits.max_failed_increments
            if budget and system.failed_increments >= budget:
                return stop(failure.status, f"{failure.reason}; {budget} failed increments, the budget")
            unstable += system.reversed_directions > reversed_before
            budget = scene.limits.max_unstable_failures
            if budget and unstable >= budget:
                return stop(failure.status, f"{failure.reason}; the tangent stiffness was indefinite in {unstable} "
                                            f"failed increments (the equilibrium path has lost its stability)")
            stalled += cuts == 0  # a run of halvings of one increment counts once (max_cutbacks caps it)
            if scene.limits.max_stalled_failures and stalled >= scene.limits.max_stalled_failures:
                return stop(failure.status, f"{failure.reason}; {stalled} increments failed while the load "
                                            f"advanced by less than {scene.limits.stall_progress:g} of a step")
            cuts += 1
            step = (target - level) / 2.0
            if cuts > scene.limits.max_cutbacks or step < MIN_INCREMENT / n:
                return stop(failure.status, failure.reason)
            continue
        if retry is None and control is not None:
            retry = control.review(factors, displacements, u_new, target, strategy.changed(-1))
            if retry is not None:
                strategy.discard()
        if retry is not None:
            step = retry
            continue
        level, u = target, u_new
        if level >= anchor + scene.limits.stall_progress / n - 1e-12:
            stalled, anchor = 0, level
        factors.append(level)
        displacements.append(u.copy())
        cuts = 0
        step = strategy.accept(run, u, level, step)
        if control is not None:
            step = control.next_step(factors, displacements, step, (strategy.changed(-2), strategy.changed(-1)))
    return LoadPath(factors, displacements, Status.CONVERGED, "", run.counter[0], list(strategy.history))


def linear_path(system, scene, deadline):
    """Small strain and no contact: one solve at full load, scaled to every level.

    Returns
    -------
    LoadPath
    """
    run = LoadRun(system, scene, deadline, _tolerance(system, scene))
    u0 = np.zeros(system.layout.ndof)
    try:
        u1 = newton(system, u0, 1.0, None, run.tol, 2, deadline, run.counter)[0]
    except IncrementFailed as failure:
        return LoadPath([0.0], [u0], failure.status, failure.reason, run.counter[0], [])
    factors = [k / run.n for k in range(run.n + 1)]
    return LoadPath(factors, [f * u1 for f in factors], Status.CONVERGED, "", run.counter[0], [])


def _tolerance(system, scene):
    return scene.fidelity.residual_tol * max(np.linalg.norm(system.f_ext), 1.0)


def _extrapolated(factors, displacements, target):
    """Secant predictor from the last two converged levels (the last level if only one).

    Newton starts closer to the solution, which saves about one iteration per increment;
    an inadmissible prediction (J <= 0) is caught by Newton, which then starts from
    the last converged state.
    """
    span = factors[-1] - factors[-2] if len(factors) >= 2 else 0.0
    if span <= 0.0:
        return displacements[-1]
    return displacements[-1] + (target - factors[-1]) / span * (displacements[-1] - displacements[-2])


def _stopped(level, why):
    return f"stopped at load fraction {level:.4g}: {why}"
