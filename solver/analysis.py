"""One candidate analysis: continuum, element geometry, load stepping, result."""

from __future__ import annotations

import math
import time

import numpy as np

from .assembly import dof_layout
from .continuum import build_continuum, cell_areas
from .elements import build_element_geometry
from .material import lame
from .newton import System
from .result import Result, Status
from .stepping import NewtonOnly, linear_path, step_loads

PHASES = ("mesh", "shape_functions", "assembly", "linear_solve", "contact", "total")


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
    stepped = _step(system, scene, deadline, effects)
    factors, displacements = stepped.factors, stepped.displacements
    out = continuum.output_node
    path = continuum.nodes[out] + np.array([d.reshape(-1, 2)[out] for d in displacements])
    return Result(
        stepped.status, stepped.reason, path=path, load_factors=np.array(factors),
        displacements=np.array([d.reshape(-1, 2) for d in displacements]),
        effects=effects, newton_iterations=stepped.iterations, factorizations=system.factorizations,
        load_reached=factors[-1],
        work={"failed_increments": system.failed_increments, "augmentations": system.augmentations},
        discs=discs, contact=stepped.history, **base,
    )


def _step(system, scene, deadline, effects):
    """Load stepping with the strategy the system calls for; records the effects that ran."""
    if system.contact is not None:
        from .contact_stepping import ContactStepping

        stepped = step_loads(system, scene, deadline, ContactStepping())
        effects.update(system.contact.effects_ran())
        return stepped
    if system.nonlinear:
        return step_loads(system, scene, deadline, NewtonOnly())
    return linear_path(system, scene, deadline)
