"""One candidate analysis: continuum, element geometry, load stepping, result."""

from __future__ import annotations

import math
import time

import numpy as np

from .assembly import dof_layout
from .continuum import build_continuum, cell_areas
from .elements import build_element_geometry
from .material import lame
from .newton import IncrementFailed, System, newton
from .result import Result, Status

PHASES = ("mesh", "shape_functions", "assembly", "linear_solve", "contact", "total")
#: Smallest increment, as a fraction of a nominal one, before load stepping gives up.
MIN_INCREMENT = 1e-6


def analyze(scene, design, deadline=None):
    """Analyse one design in one scene.

    Parameters
    ----------
    scene : Scene
    design : Design
    deadline : float, optional
        Wall-clock budget in seconds (default ``scene.limits.deadline``).

    Returns
    -------
    Result
        Never raises for a physics failure: the status says what happened. An
        unexpected internal error is returned as ``internal_error`` with the
        exception in ``reason``, so that a campaign goes on and the bug is visible.
    """
    start = time.perf_counter()
    budget = scene.limits.deadline if deadline is None else float(deadline)
    timings = dict.fromkeys(PHASES, 0.0)
    try:
        result = _analyze(scene, design, time.monotonic() + budget, timings)
    except Exception as err:  # a bug must not stop a campaign; the reason says what broke
        result = Result(Status.INTERNAL_ERROR, f"{type(err).__name__}: {err} ({_where(err)})")
    timings["total"] = time.perf_counter() - start
    result.timings = timings
    return result


def _where(err):
    """``file:line in function`` of the innermost frame of an exception."""
    import os
    import traceback

    frame = traceback.extract_tb(err.__traceback__)[-1]
    return f"at {os.path.basename(frame.filename)}:{frame.lineno} in {frame.name}"


def _analyze(scene, design, deadline, timings):
    if not (np.all(np.isfinite(design.masks)) and math.isfinite(design.load)):
        return Result(Status.INFEASIBLE, "the design holds a non-finite number")
    t0 = time.perf_counter()
    continuum, reason = build_continuum(scene, design.masks)
    timings["mesh"] = time.perf_counter() - t0
    region = scene.mesh.region_area
    if continuum is None:
        return Result(Status.INFEASIBLE, reason)
    t0 = time.perf_counter()
    geometry = build_element_geometry(
        continuum.nodes, continuum.cells, scene.fidelity.quadrature, scene.fidelity.gradient_correction
    )
    timings["shape_functions"] = time.perf_counter() - t0
    base = dict(
        volume_fraction=continuum.area / region,
        nodes=continuum.nodes,
        cells=continuum.cells,
    )
    if np.any(geometry.bad_cells):
        n_bad = int(np.count_nonzero(geometry.bad_cells))
        return Result(Status.INFEASIBLE, f"{n_bad} cell(s) degenerate after smoothing", **base)
    mu, lam = lame(scene.E, scene.nu)
    layout = dof_layout(continuum.cells, continuum.fixed)
    f_ext = np.zeros(layout.ndof)
    f_ext[2 * continuum.input_node : 2 * continuum.input_node + 2] = design.load * np.asarray(
        scene.input_direction
    )
    system = System(
        layout, geometry.dNdX, geometry.weights * scene.thickness, mu, lam,
        scene.effects.geometric_nonlinearity, f_ext, continuum.nodes, None, timings,
    )
    effects = {"geometric_nonlinearity": system.nonlinear, "contact": False, "friction": False}
    discs = np.vstack([scene.obstacle_array, design.discs])
    contact_history = []
    if scene.effects.contact != "off" and len(discs):
        from .contact import contact_term, drop_resting_discs

        contact_discs = discs
        if scene.contact.rest_overlap == "drop":
            contact_discs, dropped = drop_resting_discs(scene, continuum, discs)
            base["dropped_discs"] = dropped
        term, reason = contact_term(scene, continuum, contact_discs, f_ext)
        if reason:
            return Result(Status.INFEASIBLE, reason, discs=discs, **base)
        system.contact = term
    if system.contact is not None:
        from .contact_stepping import step_loads_with_contact

        stepping = step_loads_with_contact(system, scene, deadline)
        factors, displacements, status, reason, iterations, contact_history = stepping
        effects.update(system.contact.effects_ran())
    else:
        stepping = _step_loads(system, scene, deadline)
        factors, displacements, status, reason, iterations = stepping
    out = continuum.output_node
    path = continuum.nodes[out] + np.array([d.reshape(-1, 2)[out] for d in displacements])
    return Result(
        status, reason, path=path, load_factors=np.array(factors),
        displacements=np.array([d.reshape(-1, 2) for d in displacements]),
        effects=effects, newton_iterations=iterations, factorizations=system.factorizations,
        load_reached=factors[-1],
        discs=discs, contact=contact_history, **base,
    )


def _step_loads(system, scene, deadline):
    """Increment the load from 0 to 1 with cut-back and regrowth.

    Increments never step over a nominal level k/n, so the nominal levels are always
    path points whatever cut-backs happened in between.
    """
    n = scene.fidelity.load_steps
    tol = scene.fidelity.residual_tol * max(np.linalg.norm(system.f_ext), 1.0)
    u = np.zeros(system.layout.ndof)
    factors, displacements = [0.0], [u.copy()]
    counter = [0]
    if not system.nonlinear and system.contact is None:
        return _linear_path(system, n, tol, deadline, counter)
    step, cuts, increments = 1.0 / n, 0, 0
    level = 0.0
    while level < 1.0 - 1e-12:
        increments += 1
        if increments > n + scene.limits.max_increments:
            return factors, displacements, Status.NOT_CONVERGED, _stopped(level, "increment cap"), counter[0]
        target = min(level + step, math.floor(level * n + 1e-9) / n + 1.0 / n, 1.0)
        guess = _extrapolated(factors, displacements, target)
        try:
            u = newton(system, guess, target, None, tol, scene.fidelity.max_newton_iterations, deadline, counter,
                       fallback=u)[0]
        except IncrementFailed as failure:
            if failure.status is Status.TIMEOUT:
                return factors, displacements, Status.TIMEOUT, _stopped(level, failure.reason), counter[0]
            cuts += 1
            step = (target - level) / 2.0
            if cuts > scene.limits.max_cutbacks or step < MIN_INCREMENT / n:
                return factors, displacements, failure.status, _stopped(level, failure.reason), counter[0]
            continue
        level = target
        factors.append(level)
        displacements.append(u.copy())
        cuts = 0
        step = min(2.0 * step, 1.0 / n)
    return factors, displacements, Status.CONVERGED, "", counter[0]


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


def _linear_path(system, n, tol, deadline, counter):
    """Small strain and no contact: one solve at full load, scaled to every level."""
    u0 = np.zeros(system.layout.ndof)
    try:
        u1 = newton(system, u0, 1.0, None, tol, 2, deadline, counter)[0]
    except IncrementFailed as failure:
        return [0.0], [u0], failure.status, failure.reason, counter[0]
    factors = [k / n for k in range(n + 1)]
    return factors, [f * u1 for f in factors], Status.CONVERGED, "", counter[0]


def _stopped(level, why):
    return f"stopped at load fraction {level:.4g}: {why}"
