"""One candidate analysis: continuum, element geometry, load stepping, result."""

from __future__ import annotations

import math
import time

import numpy as np

from .geometry.continuum import build_continuum, cell_areas
from .geometry.elements import build_element_geometry
from .inputs.result import Result, Status
from .mechanics.assembly import dof_layout
from .mechanics.material import lame
from .mechanics.newton import System
from .stepping.loop import NewtonOnly, linear_path, step_loads
from .stepping.resolution import TurnControl

PHASES = ("mesh", "shape_functions", "assembly", "linear_solve", "contact", "total")


def analyze(scene, design, deadline=None, clock=None):
    """Analyse one design in one scene.

    Parameters
    ----------
    scene : Scene
    design : Design
    deadline : float, optional
        Budget in seconds (default ``scene.limits.deadline``), on ``clock``.
    clock : callable, optional
        Returns the time (s) the deadline is measured on: ``time.thread_time`` gives a
        CPU-time budget, which the load of the machine does not shorten. Default
        (None): the wall clock, ``time.monotonic``.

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
        now = time.monotonic() if clock is None else clock()
        result = _analyze(scene, design, now + budget, timings, clock)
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


def _analyze(scene, design, deadline, timings, clock=None):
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
    if scene.fidelity.subcell and not np.any(geometry.bad_cells):
        continuum, geometry = _refined(continuum, scene.fidelity.subcell)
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
        scene.effects.geometric_nonlinearity, f_ext, continuum.nodes, None, timings, clock=clock,
    )
    effects = {"geometric_nonlinearity": system.nonlinear, "contact": False, "friction": False,
               "self_contact": False}
    discs = np.vstack([scene.obstacle_array, design.discs])
    if scene.effects.contact != "off" and len(discs):
        from .contact.discs import contact_term, drop_resting_discs

        contact_discs = discs
        if scene.contact.rest_overlap == "drop":
            contact_discs, dropped = drop_resting_discs(scene, continuum, discs)
            base["dropped_discs"] = dropped
        term, reason = contact_term(scene, continuum, contact_discs, f_ext)
        if reason:
            return Result(Status.INFEASIBLE, reason, discs=discs, **base)
        system.contact = term
    discs_built = system.contact is not None
    system.self_contact = _self_contact_term(scene, continuum, timings)
    if system.self_contact is not None and system.contact is None:
        from .contact.discs import idle_contact_term

        system.contact = idle_contact_term(scene, continuum, discs)  # the contact stepping runs it
    control = TurnControl.for_scene(scene, continuum.output_node)
    stepped = _step(system, scene, deadline, effects, discs_built, control)
    history = stepped.history if discs_built or scene.effects.contact != "off" else []
    factors, displacements = stepped.factors, stepped.displacements
    out = continuum.output_node
    path = continuum.nodes[out] + np.array([d.reshape(-1, 2)[out] for d in displacements])
    displacements = np.array([d.reshape(-1, 2) for d in displacements])
    self_history = system.self_contact.history[: len(factors)] if system.self_contact is not None else []
    checked = system.self_contact.crossing_history if system.self_contact is not None else []
    if len(checked) == len(factors):  # the stepping checked every accepted level already
        crossings = np.array(checked, dtype=np.int64)
    else:
        crossings = _crossings(scene, continuum, displacements, timings)
    return Result(
        stepped.status, stepped.reason, path=path, load_factors=np.array(factors),
        displacements=displacements,
        effects=effects, newton_iterations=stepped.iterations, factorizations=system.factorizations,
        load_reached=factors[-1],
        work={"failed_increments": system.failed_increments, "augmentations": system.augmentations,
              "reversed_directions": system.reversed_directions},
        discs=discs, contact=history, self_contact=self_history, crossings=crossings, **base,
    )


def _refined(continuum, level):
    """The continuum cut into quadratic triangles and their element geometry (solver/geometry/subcell.py)."""
    from .geometry.subcell import p2_element_geometry, refine_continuum

    refined = refine_continuum(continuum, level)
    return refined, p2_element_geometry(refined.nodes, refined.cells)


def _self_contact_term(scene, continuum, timings):
    """The self-contact term, or None ('off', or 'auto' and no parts can meet)."""
    if scene.effects.self_contact == "off":
        return None
    from .contact.self_contact import self_contact_term

    t0 = time.perf_counter()
    term = self_contact_term(scene, continuum)
    timings["self_contact"] = timings.get("self_contact", 0.0) + time.perf_counter() - t0
    return term


def _crossings(scene, continuum, displacements, timings):
    """Boundary-edge pairs that cross at every converged level (docs/contact.md, "Crossings")."""
    from .contact.self_contact import CROSSING_TOL_FACTOR, crossing_counts

    t0 = time.perf_counter()
    tol = CROSSING_TOL_FACTOR * scene.contact.penetration_tol * scene.cell_radius
    counts = crossing_counts(continuum.nodes, continuum.cells, displacements, tol)
    timings["crossing_check"] = time.perf_counter() - t0
    return counts


def _step(system, scene, deadline, effects, discs_built=True, control=None):
    """Load stepping with the strategy the system calls for; records the effects that ran.

    ``control`` (a TurnControl or None) refines where the traced path turns; a linear
    analysis without contact traces a straight line and needs none.
    """
    if system.contact is not None:
        from .stepping.contact_stepping import ContactStepping

        stepped = step_loads(system, scene, deadline, ContactStepping(), control)
        if discs_built:
            effects.update(system.contact.effects_ran())
        else:  # the stepping ran for self-contact alone: its overhead is self-contact's
            system.timings["self_contact"] = system.timings.get("self_contact", 0.0) + system.timings["contact"]
            system.timings["contact"] = 0.0
        if system.self_contact is not None:
            effects["self_contact"] = True
            effects["friction"] = effects["friction"] or system.self_contact.effects_ran()["self_friction"]
        return stepped
    if system.nonlinear:
        return step_loads(system, scene, deadline, NewtonOnly(), control)
    return linear_path(system, scene, deadline)
