"""Newton-Raphson for one load increment, with an energy/residual line search.

The system is R(u) = f_int(u) + f_contact(u) - lam * f_ext = 0 over the free dofs.
A trial state that is inadmissible (J <= 0 or non-finite) is rejected and the step
shortened by 10x. An admissible trial is accepted when it lowers the residual
norm or, without friction (the problem is then the minimisation of the total
potential), when it lowers the potential (Armijo).

Descent. Where the tangent is indefinite (a member buckling against another, a state
past a stability limit of this branch) the Newton direction can raise the potential:
accepting such steps because the residual fell made Newton cycle between two states
for the rest of its iterations. Without friction a Newton direction along which the
potential rises (R . du > 0) is therefore reversed (docs/performance.md, "Descent on
indefinite tangents").

Factor reuse: the factorisation is the dominant cost (about 10x a back-solve here),
so an iteration keeps the previous factor while it still contracts the residual by
at least ``REUSE_CONTRACTION`` with a full step, also across increments; otherwise the
tangent is re-assembled and re-factorised at the current state (a full Newton step).
The converged state satisfies the same residual test either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ._kernels import constant_parts
from .assembly import assemble
from .linsolve import SingularSystem, factorize_and_solve

#: Smallest line-search step before an increment is declared failed.
MIN_STEP = 1e-4
#: Line-search trials per Newton iteration.
MAX_LINE_SEARCH = 12
#: Keep a factorisation while each iteration shrinks the residual at least this much.
REUSE_CONTRACTION = 0.2
#: Stall test (``scene.limits.newton_stall``): the residual counts as reduced when it
#: falls below this fraction of the smallest one so far.
STALL_REDUCTION = 0.9


@dataclass
class System:
    """Everything fixed during one analysis.

    Attributes
    ----------
    layout : DofLayout
    dNdX : ndarray (c, q, 6, 2)
    weights : ndarray (c, q)
        Quadrature weights times thickness (mm^3).
    mu, lam : float
    nonlinear : bool
    f_ext : ndarray (ndof,)
        Applied load at full load factor (N).
    reference : ndarray (p, 2)
        Reference node positions (mm).
    contact : object or None
        A contact term (see :mod:`solver.contact.discs`) or None.
    timings : dict
        Accumulates seconds per phase.
    """

    layout: object
    dNdX: np.ndarray
    weights: np.ndarray
    mu: float
    lam: float
    nonlinear: bool
    f_ext: np.ndarray
    reference: np.ndarray
    contact: object
    timings: dict
    factor: object = None  #: the last factorised tangent, reused while it still converges
    ordering: object = None  #: fill-reducing ordering of the tangent's pattern (solver.mechanics.linsolve.Ordering)
    factorizations: int = 0  #: tangent factorisations so far
    failed_increments: int = 0  #: increment solves that failed (each one cut back)
    augmentations: int = 0  #: contact multiplier updates
    reversed_directions: int = 0  #: Newton directions reversed because the potential rose along them
    self_contact: object = None  #: a self-contact term (see :mod:`solver.contact.self_contact`) or None
    self_state: object = None  #: its current state (pairs, multipliers), owned by the stepping
    clock: object = None  #: the deadline's clock (a callable returning s); None: time.monotonic
    _constant_parts: tuple = None

    def now(self):
        """The time on the deadline's clock (s): ``clock()``, or ``time.monotonic()`` by default."""
        return time.monotonic() if self.clock is None else self.clock()

    def constant_parts(self):
        """The deformation-independent parts of the cells' force and tangent, made once.

        See :func:`solver.mechanics._kernels.constant_parts`; None for linear elasticity.
        """
        if self._constant_parts is None and self.nonlinear:
            self._constant_parts = constant_parts(self.dNdX, self.weights, self.mu)
        return self._constant_parts


@dataclass
class Evaluation:
    potential: float
    residual: np.ndarray  # free dofs
    data: np.ndarray  # tangent values
    f_int: np.ndarray  # all dofs, internal + contact (N)
    bad_cells: np.ndarray
    admissible: bool
    extra: object = None  #: free x free tangent outside the element pattern (self-contact), or None


class IncrementFailed(Exception):
    """One increment did not converge; ``status`` and ``reason`` say why."""

    def __init__(self, status, reason):
        super().__init__(reason)
        self.status, self.reason = status, reason


def evaluate(system, u, load_factor, contact_state, with_tangent=True):
    """Assemble potential, free residual and (unless ``with_tangent`` is False) tangent."""
    t0 = time.perf_counter()
    energy, f_int, data, bad = assemble(
        system.layout, u, system.dNdX, system.weights, system.mu, system.lam, system.nonlinear,
        with_tangent=with_tangent, constant=system.constant_parts(),
        stop_at_bad=not with_tangent,  # a trial that inverts an element is only rejected
    )
    system.timings["assembly"] += time.perf_counter() - t0
    if data is None:
        data = np.zeros(len(system.layout.indices))  # contact may add into it; unused
    if system.contact is not None and contact_state is not None and len(bad) == 0:
        t1 = time.perf_counter()
        e_c, f_c = system.contact.add_to(data, u, contact_state)
        energy += e_c
        f_int = f_int + f_c
        system.timings["contact"] += time.perf_counter() - t1
    extra = None
    if system.self_contact is not None and system.self_state is not None and len(bad) == 0:
        e_s, f_s, extra = system.self_contact.add_to(u, system.self_state)
        energy += e_s
        if f_s is not None:  # nothing is added while no pair acts (bitwise the same path)
            f_int = f_int + f_s
    potential = energy - load_factor * float(system.f_ext @ u)
    residual = (f_int - load_factor * system.f_ext)[system.layout.free]
    admissible = len(bad) == 0 and np.isfinite(potential) and np.all(np.isfinite(residual))
    return Evaluation(potential, residual, data, f_int, bad, bool(admissible), extra)


def tangent_matrix(system, evaluation):
    """Free-dof tangent (csr) of an evaluation: the element pattern plus any self-contact block."""
    matrix = system.layout.matrix(evaluation.data)
    return matrix if evaluation.extra is None else (matrix + evaluation.extra).tocsr()


def is_symmetric(system):
    """The tangent is symmetric (no friction acting in any contact term)."""
    return all(term is None or term.symmetric for term in (system.contact, system.self_contact))


def newton(system, u, load_factor, contact_state, tol, max_iterations, deadline, counter, fallback=None,
           stall=0):
    """Solve one increment from the start ``u`` (not modified).

    ``fallback`` is the last converged state, used when ``u`` (a prediction) is
    inadmissible. With ``stall`` > 0 the increment fails as soon as ``stall``
    iterations in a row have not brought the residual norm below ``STALL_REDUCTION``
    of the smallest of the iterations before them (at a limit point or in a cycle the
    remaining iterations would be spent for nothing).

    Returns
    -------
    u : ndarray (ndof,)
        Converged displacement.
    evaluation : Evaluation
        At the converged state.

    Raises
    ------
    IncrementFailed
    """
    from ..inputs.result import Status

    u = u.copy()
    free = system.layout.free
    # A factor handed on from the last increment serves the first iteration: the tangent
    # at the start is then not needed (it is assembled later if the factor is dropped).
    factor = system.factor
    with_tangent = factor is None
    current = evaluate(system, u, load_factor, contact_state, with_tangent=with_tangent)
    if not current.admissible and fallback is not None:
        u = fallback.copy()  # the predictor inverted an element: start from the last state
        current = evaluate(system, u, load_factor, contact_state, with_tangent=with_tangent)
    if not current.admissible:
        raise IncrementFailed(Status.INVERTED_ELEMENT, "the start of the increment is inadmissible")
    symmetric = is_symmetric(system)
    variational = symmetric
    norms = [np.linalg.norm(current.residual)]  # after each iteration, the start first
    for iteration in range(max_iterations):
        if _converged(current, tol):
            _keep_factor_if_cheap(system, iteration)
            return u, current
        if system.now() > deadline:
            raise IncrementFailed(Status.TIMEOUT, "the analysis deadline passed")
        counter[0] += 1
        if system.contact is not None:
            system.contact.iteration(contact_state)
        if system.self_contact is not None and system.self_state is not None:
            system.self_contact.iteration(system.self_state)
        du = np.zeros_like(u)
        if factor is None:
            if not with_tangent:  # the current state was evaluated without its tangent
                current = evaluate(system, u, load_factor, contact_state)
            factor, du[free] = _factorize_and_solve(system, current, symmetric, -current.residual)
            system.factor = factor
        else:
            du[free] = _back_solve(system, factor, -current.residual)
        if variational and float(current.residual @ du[free]) > 0.0:
            du = -du  # an indefinite tangent: Newton's direction climbs the potential, its reverse descends
            system.reversed_directions += 1
        norm0 = np.linalg.norm(current.residual)
        first = 1.0
        if system.self_contact is not None and system.self_state is not None:
            first = system.self_contact.step_limit(u, du, system.self_state)  # no deep pass-through
        u, current, step = _line_search(system, u, du, current, load_factor, contact_state, variational, first)
        with_tangent = False
        norms.append(np.linalg.norm(current.residual))
        if step < 1.0 or norms[-1] > REUSE_CONTRACTION * norm0:
            factor = None
        if stall and _stalled(norms, stall) and not _converged(current, tol):
            raise IncrementFailed(
                Status.NOT_CONVERGED,
                f"Newton stalled: {stall} iterations did not reduce the residual below "
                f"{STALL_REDUCTION:g} of {min(norms[1:-stall]):.3g} N",
            )
    if _converged(current, tol):
        _keep_factor_if_cheap(system, max_iterations)
        return u, current
    raise IncrementFailed(
        Status.NOT_CONVERGED,
        f"Newton did not converge in {max_iterations} iterations "
        f"(residual {np.linalg.norm(current.residual):.3g} N > {tol:.3g} N)",
    )


def _stalled(norms, window):
    """The last ``window`` residual norms all stay above ``STALL_REDUCTION`` of the best before them.

    ``norms[0]`` (the start of the increment) is left out: the first iterate of a large
    increment often has a far larger residual than its start while Newton is on course.
    """
    return len(norms) > window + 1 and min(norms[-window:]) > STALL_REDUCTION * min(norms[1:-window])


#: Residuals below this fraction of the internal-force norm are round-off.
ROUND_OFF = 1e-11


def _converged(evaluation, tol):
    """Residual below the tolerance, or below what round-off allows at this stress level."""
    norm = np.linalg.norm(evaluation.residual)
    return norm <= tol or norm <= ROUND_OFF * np.linalg.norm(evaluation.f_int)


#: An increment that converged within this many iterations hands its factor to the next.
REUSE_ACROSS_INCREMENTS = 3


def _keep_factor_if_cheap(system, iterations):
    """Pass the factor on only when the response looks mildly nonlinear.

    A stale factor at a strongly nonlinear state costs a wasted iteration before the
    contraction test rejects it, so it is carried over only after a quick increment.
    """
    if iterations > REUSE_ACROSS_INCREMENTS:
        system.factor = None


def _factorize_and_solve(system, evaluation, symmetric, rhs):
    """Factorise the tangent of ``evaluation`` and solve for ``rhs``: (Factor, x)."""
    from ..inputs.result import Status

    system.factorizations += 1
    t0 = time.perf_counter()
    try:
        factor, x = factorize_and_solve(tangent_matrix(system, evaluation), rhs, symmetric, system.ordering)
        system.ordering = factor.ordering or system.ordering
        return factor, x
    except SingularSystem as err:
        raise IncrementFailed(Status.SINGULAR_SYSTEM, str(err)) from None
    finally:
        system.timings["linear_solve"] += time.perf_counter() - t0


def _back_solve(system, factor, rhs):
    from ..inputs.result import Status

    t0 = time.perf_counter()
    try:
        return factor.solve(rhs)
    except SingularSystem as err:
        raise IncrementFailed(Status.SINGULAR_SYSTEM, str(err)) from None
    finally:
        system.timings["linear_solve"] += time.perf_counter() - t0


def _line_search(system, u, du, current, load_factor, contact_state, variational, first=1.0):
    """Return the accepted state, its evaluation (without tangent) and the step length.

    ``first`` is the first step tried (1 unless a contact term caps it).
    """
    from ..inputs.result import Status

    slope = float(current.residual @ du[system.layout.free])
    norm0 = np.linalg.norm(current.residual)
    step = first
    for _ in range(MAX_LINE_SEARCH):
        trial = evaluate(system, u + step * du, load_factor, contact_state, with_tangent=False)
        if not trial.admissible:
            step *= 0.1  # an inverted trial says the step is far too long
        elif _acceptable(trial, current, step, slope, norm0, variational):
            return u + step * du, trial, step
        else:
            step *= 0.5
        if step < MIN_STEP:
            break
    if trial.admissible and np.linalg.norm(trial.residual) < 10 * norm0:
        return u + step * du, trial, step  # let the iteration cap decide
    raise IncrementFailed(
        Status.INVERTED_ELEMENT if not trial.admissible else Status.NOT_CONVERGED,
        "every line-search trial inverted an element" if not trial.admissible
        else "the line search found no descent",
    )


def _acceptable(trial, current, step, slope, norm0, variational):
    if np.linalg.norm(trial.residual) < norm0:
        return True
    if not variational:
        return False
    scale = 1e-12 * max(abs(current.potential), 1.0)
    return trial.potential <= current.potential + 1e-4 * step * slope + scale
