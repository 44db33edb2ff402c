"""Contact with rigid discs: kernels, tangents, onset, kinks, equilibrium, pruning, statuses.

Expectations come from outside the contact code wherever possible: contact-free and
propped (roller-supported) analyses of the plain solver, exact segment-to-circle
distances written out here, Hertz's plane-strain formulas, and statics.
"""

import time

import numpy as np
import pytest

import solver.contact._disc_kernels
import solver.contact.discs as contact_module
from solver import Design, Scene, Status, analyze
from solver.analysis import PHASES
from solver.contact.discs import DiscMotion, boundary_edges, contact_term
from solver.geometry.continuum import build_continuum
from solver.geometry.elements import build_element_geometry
from solver.inputs.scene import Obstacle
from solver.mechanics.assembly import assemble, dof_layout
from solver.mechanics.material import lame
from solver.mechanics.newton import System
from solver.stepping.contact_stepping import ContactStepping
from solver.stepping.loop import step_loads

from helpers import central_difference_tangent

NO_MASKS = np.zeros((0, 5))
TIP = (34.64, 4.75)  # output point of the cantilever (snaps to the upper tip node)


# -- scenes and helpers --------------------------------------------------------------------


def cantilever(load_point=(17.3, 4.75), direction=(0.0, -1.0), obstacles=(), props=(), steps=10,
               nonlinear=False, mu=0.0, mode="auto", **sections):
    """A 20 x 3 cell honeycomb cantilever (34.6 x 5 mm) clamped at x = 0, no smoothing.

    ``props`` are nodes (x, y) held in y only: rollers that stand in for a disc.
    """
    supports = [{"box": [-0.1, -1.0, 0.1, 10.0], "fix": "xy"}]
    supports += [{"box": [x - 0.01, y - 0.01, x + 0.01, y + 0.01], "fix": "y"} for x, y in props]
    return Scene.from_mapping({
        "domain": {"cells_x": 20, "cells_y": 3, "cell_radius": 1.0},
        "supports": supports,
        "input": {"point": list(load_point), "direction": list(direction)},
        "output": {"point": list(TIP)},
        "obstacles": [{"center": [float(c[0]), float(c[1])], "radius": float(r)} for c, r in obstacles],
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": nonlinear, "contact": mode, "friction": mu},
        "fidelity": {"load_steps": steps},
        **sections,
    })


def beam_geometry():
    continuum, _ = build_continuum(cantilever(), NO_MASKS)
    return continuum, boundary_edges(continuum.cells)


def min_gap(x, edges, centre, radius):
    """Exact smallest distance from the boundary segments to a circle (written out here)."""
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    e = b - a
    t = np.clip(np.sum((centre - a) * e, axis=1) / np.sum(e * e, axis=1), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * e - centre, axis=1)) - radius)


def inside(x, edges, point):
    """Crossing-number point-in-material test (written out here)."""
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    crossing = (a[:, 1] > point[1]) != (b[:, 1] > point[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (point[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.count_nonzero(crossing & (point[0] < xc)) % 2 == 1


def first_touch(x0, u1, edges, centre, radius, lo=0.0, hi=1.0):
    """Load factor at which x0 + lam u1 first touches the disc (bisection)."""
    if min_gap(x0 + hi * u1, edges, centre, radius) > 0.0:
        return np.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if min_gap(x0 + mid * u1, edges, centre, radius) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def angle(a, b):
    """Angle between two vectors (degrees)."""
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def active_discs(result):
    return np.array([level.active for level in result.contact])


def onset_bracket(result, disc):
    """(last level with the disc open, first level with it touched)."""
    active = active_discs(result)[:, disc]
    k = int(np.argmax(active))
    assert active[k], "the disc was never touched"
    return result.load_factors[k - 1], result.load_factors[k], k


def build_system(scene, design, motion=None):
    """What solver.analyze builds, kept here so tests can drive the stepping directly."""
    continuum, _ = build_continuum(scene, design.masks)
    geometry = build_element_geometry(
        continuum.nodes, continuum.cells, scene.fidelity.quadrature, scene.fidelity.gradient_correction
    )
    mu, lam = lame(scene.E, scene.nu)
    layout = dof_layout(continuum.cells, continuum.fixed)
    f_ext = np.zeros(layout.ndof)
    f_ext[2 * continuum.input_node : 2 * continuum.input_node + 2] = design.load * np.asarray(scene.input_direction)
    discs = np.vstack([scene.obstacle_array, design.discs])
    term, reason = contact_term(scene, continuum, discs, f_ext, motion)
    assert not reason
    system = System(
        layout, geometry.dNdX, geometry.weights * scene.thickness, mu, lam,
        scene.effects.geometric_nonlinearity, f_ext, continuum.nodes, term, dict.fromkeys(PHASES, 0.0),
    )
    return system, continuum


def internal_forces(system, u):
    return assemble(system.layout, u, system.dNdX, system.weights, system.mu, system.lam, system.nonlinear)[1]


# -- geometry and set-up ---------------------------------------------------------------------


def test_boundary_edges_have_the_material_on_their_left():
    continuum, edges = beam_geometry()
    x = continuum.nodes
    sides = np.sort(np.stack([continuum.cells, np.roll(continuum.cells, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    keys, counts = np.unique(sides, axis=0, return_counts=True)
    assert len(edges) == np.count_nonzero(counts == 1)
    # A point just left of each edge's midpoint is inside the material, just right is outside.
    mid = 0.5 * (x[edges[:, 0]] + x[edges[:, 1]])
    e = x[edges[:, 1]] - x[edges[:, 0]]
    left = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    assert all(inside(x, edges, m + 1e-3 * n) for m, n in zip(mid, left))
    assert not any(inside(x, edges, m - 1e-3 * n) for m, n in zip(mid, left))


def test_disc_penetrating_at_rest_makes_the_design_infeasible():
    continuum, edges = beam_geometry()
    v = np.argmin(np.abs(continuum.nodes[:, 0] - 28.58) + np.abs(continuum.nodes[:, 1] + 0.25))
    below = continuum.nodes[v] - [0.0, 2.0]
    delta = 1e-3  # the default clearance: penetration_tol x cell radius
    overlapping = analyze(cantilever(obstacles=[(below + [0, 0.1], 2.0)]), Design(NO_MASKS, 10.0))
    assert overlapping.status is Status.INFEASIBLE
    assert overlapping.reason.startswith("disc penetrates material at rest")
    centre_inside = analyze(cantilever(obstacles=[((10.0, 2.0), 0.2)]), Design(NO_MASKS, 10.0))
    assert centre_inside.status is Status.INFEASIBLE and "centre is inside" in centre_inside.reason
    too_close = analyze(cantilever(obstacles=[(below - [0, 0.5 * delta], 2.0)]), Design(NO_MASKS, 10.0))
    assert too_close.status is Status.INFEASIBLE
    clear = analyze(cantilever(obstacles=[(below - [0, 2 * delta], 2.0)]), Design(NO_MASKS, 10.0))
    assert clear.status is Status.CONVERGED


def test_discs_too_small_to_resolve_are_ignored():
    # r = 0.1 mm, f = 0.005: R = 0.5 um, below the 1 um penetration tolerance.
    design = Design([[20.0, -0.4, 0.1, 1, 0.005]], 40.0)
    result = analyze(cantilever(mode="on", nonlinear=True), design)
    plain = analyze(cantilever(mode="off", nonlinear=True), design)
    assert result.ok and np.array_equal(result.path, plain.path)
    assert not active_discs(result).any()


def test_contact_kernels_match_their_numpy_twins():
    term, layout, state, u = _perturbed_contact(seed=3)
    for frozen in (False, True):
        if frozen:
            rng = np.random.default_rng(1)
            state.mode[:] = rng.integers(0, 3, term.npairs)
        d_numba, d_numpy = np.zeros(len(layout.indices)), np.zeros(len(layout.indices))
        a = term.evaluate(u, state, d_numba, use_numba=True)
        b = term.evaluate(u, state, d_numpy, use_numba=False)
        assert a.active.any() and a.friction
        np.testing.assert_allclose(d_numba, d_numpy, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.force, b.force, rtol=1e-12, atol=1e-10)
        assert a.energy == pytest.approx(b.energy, rel=1e-12, abs=1e-12)
        for name in ("gap", "pressure", "xi", "tau", "trial", "theta", "grad_t"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)
        for name in ("active", "regime", "slip"):
            assert np.array_equal(getattr(a, name), getattr(b, name))
    x = term.reference + u.reshape(-1, 2)
    probes = np.vstack([term.discs, [[10.0, 2.0, 1.0], [10.0, -2.0, 1.0], [40.0, 2.0, 1.0]]])
    ids = np.arange(len(probes))
    inside_numba, inside_numpy = np.zeros(len(ids), dtype=bool), np.zeros(len(ids), dtype=bool)
    solver.contact._disc_kernels.centres_inside(x, term.edges, probes, ids, inside_numba)
    contact_module.centres_inside_numpy(x, term.edges, probes, ids, inside_numpy)
    assert np.array_equal(inside_numba, inside_numpy) and inside_numba[-3:].tolist() == [True, False, False]


def test_normal_kernel_matches_twin_for_centres_on_and_near_an_edge():
    # A centre on the edge takes the reversed outward normal; one a hair off it, far
    # pairs with and without a multiplier, a vertex, and a zero-length edge.
    x = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 1.0]])
    edges = np.array([[0, 1], [1, 2], [2, 3]])
    edge_dofs = np.column_stack([2 * edges[:, 0], 2 * edges[:, 0] + 1, 2 * edges[:, 1], 2 * edges[:, 1] + 1])
    slots = np.arange(len(edges) * 16).reshape(len(edges), 16)
    discs = np.array([[1.0, 0.0, 0.3], [1.0, 1e-15, 0.3], [1.0, -5.0, 0.5], [-0.1, -0.1, 0.2], [2.5, 1.0, 0.4]])
    pair_edge, pair_disc = np.array([0, 0, 0, 0, 1, 2]), np.array([0, 1, 2, 3, 2, 4])
    m = len(pair_edge)
    lam = np.array([0.0, 0.5, 0.0, 0.2, 0.7, 0.0])
    eps, w, mode = np.full(m, 50.0), np.linspace(0.5, 1.5, m), np.zeros(m, dtype=np.int8)
    outs = []
    for kernel in (solver.contact._disc_kernels.normal_contact, contact_module.normal_contact_numpy):
        out = dict(force=np.zeros(x.size), data=np.zeros(slots.size), gap=np.empty(m), pressure=np.empty(m),
                   normal=np.empty((m, 2)), dist=np.empty(m), xi=np.empty(m), regime=np.empty(m, dtype=np.int8),
                   active=np.empty(m, dtype=bool))
        with np.errstate(divide="ignore", invalid="ignore"):  # the twin's masked zero-length edge
            out["energy"] = kernel(x, discs, edges, edge_dofs, slots, pair_edge, pair_disc, eps, w, lam, mode, **out)
        outs.append(out)
    fast, slow = outs
    np.testing.assert_array_equal(fast["normal"][0], [0.0, 1.0])  # minus the outward normal (0, -1)
    np.testing.assert_allclose(fast["normal"][1], [0.0, 1.0])
    assert fast["active"][:2].all() and not fast["active"][2] and not fast["active"][5]
    for name in ("gap", "pressure", "dist", "xi", "normal", "force", "data"):
        np.testing.assert_allclose(fast[name], slow[name], rtol=1e-12, atol=1e-12)
    assert np.array_equal(fast["active"], slow["active"]) and np.array_equal(fast["regime"], slow["regime"])
    assert fast["energy"] == pytest.approx(slow["energy"], rel=1e-12)


def test_pair_gap_kernel_matches_twin_and_disc_gaps_are_the_minimum_over_all_pairs():
    term, layout, state, u = _perturbed_contact(seed=5)
    x = term.reference + u.reshape(-1, 2)
    discs, e, d = term.discs, term.edges[term.pair_edge], term.pair_disc
    exact = contact_module.segment_gaps(x[e[:, 0]], x[e[:, 1]], discs[d, :2], discs[d, 2])
    rough = np.empty(term.npairs)
    solver.contact._disc_kernels.pair_gaps(x, term.edges, term.pair_edge, term.pair_disc, discs, rough)
    np.testing.assert_allclose(rough, exact, rtol=0.0, atol=1e-12)
    assert (exact < 0.0).any() and (exact > 1.0).any()  # touching and far pairs both present
    brute = np.full(len(discs), np.inf)
    np.minimum.at(brute, d, exact)
    assert np.array_equal(term.disc_gaps(u, 1.0), brute)  # the candidates hold every minimum


def test_contact_tangent_matches_finite_differences():
    term, layout, state, u = _perturbed_contact(seed=5, mu=0.0)
    ev = term.evaluate(u, state)
    regimes = np.bincount(ev.regime[ev.active], minlength=3)
    assert regimes[0] > 0 and regimes[1] > 0, "both the edge interior and vertices must be in contact"
    error = _tangent_error(term, layout, state, u)
    assert error < 1e-7


def test_contact_force_is_the_gradient_of_the_energy():
    term, layout, state, u = _perturbed_contact(seed=7, mu=0.0)
    free = layout.free
    h = 1e-6
    grad = np.zeros(len(free))
    for j, dof in enumerate(free):
        up, um = u.copy(), u.copy()
        up[dof] += h
        um[dof] -= h
        grad[j] = (term.evaluate(up, state).energy - term.evaluate(um, state).energy) / (2 * h)
    force = term.evaluate(u, state).force[free]
    assert np.abs(grad - force).max() < 1e-6 * np.abs(force).max()


def _perturbed_contact(seed, mu=0.3):
    """A cantilever whose boundary is pushed into discs at edge midpoints and vertices."""
    rng = np.random.default_rng(seed)
    continuum, edges = beam_geometry()
    x = continuum.nodes
    obstacles = []
    mid_y = 0.5 * (x[edges[:, 0], 1] + x[edges[:, 1], 1])
    top_or_bottom = np.flatnonzero((mid_y < 0.1) | (mid_y > 4.4))
    for e in rng.choice(top_or_bottom, 5, replace=False):  # small discs facing edge interiors
        a, b = x[edges[e]]
        t = (b - a) / np.linalg.norm(b - a)
        obstacles.append((0.5 * (a + b) + np.array([t[1], -t[0]]) * 0.1, 0.05))
    for v in (np.argmin(np.abs(x[:, 0] - 16.45) + np.abs(x[:, 1] + 0.25)),):  # a disc under a vertex
        obstacles.append((x[v] - [0.0, 2.05], 2.0))
    scene = cantilever(obstacles=obstacles, mu=mu, mode="on")
    continuum, _ = build_continuum(scene, NO_MASKS)
    layout = dof_layout(continuum.cells, continuum.fixed)
    term, reason = contact_term(scene, continuum, scene.obstacle_array, None)
    assert not reason
    term.bind(layout)
    u = 0.02 * rng.standard_normal(x.shape) + 0.1 * np.sign(x - x.mean(axis=0)) * [0.0, 1.0]
    u[:, 1] -= 0.12 * (x[:, 0] / 16.45) ** 2  # bring the vertex onto its disc
    u[continuum.fixed] = 0.0
    u = u.ravel()
    state = term.initial_state()
    ev = term.evaluate(u, state)
    state.lam_n[:] = ev.active * 20.0 * rng.random(term.npairs)
    state.anchor[:] = np.where(ev.active, ev.regime, -1)
    state.xi0[:] = ev.xi - 0.02 * rng.standard_normal(term.npairs)
    state.theta0[:] = np.arctan2(ev.normal[:, 1], ev.normal[:, 0]) - 0.003 * rng.standard_normal(term.npairs)
    # Half the pairs carry a tangential multiplier far above mu p: those slip.
    state.lam_t[:] = rng.choice([0.0, 3.0], term.npairs) * mu * ev.pressure * rng.choice([-1, 1], term.npairs)
    return term, layout, state, u


def _tangent_error(term, layout, state, u, h=1e-5):
    data = np.zeros(len(layout.indices))
    term.evaluate(u, state, data)
    K = layout.matrix(data).toarray()
    K_fd = central_difference_tangent(term, u, state, layout.free, h)
    return np.abs(K - K_fd).max() / np.abs(K).max()


# -- the paper's Fig. 5 scenarios (small strain, so the expectations are exact linear solves) --


def _lever_setup(gap, radius):
    """Load at mid-span, disc under the bottom vertex at x = 28.6 mm (between load and tip)."""
    continuum, edges = beam_geometry()
    x = continuum.nodes
    vertex = int(np.argmin(np.abs(x[:, 0] - 28.58) + np.abs(x[:, 1] + 0.25)))
    centre = x[vertex] - [0.0, gap + radius]
    return continuum, edges, vertex, centre


def test_fig5a_one_disc_makes_the_tip_path_back_track():
    load, radius = Design(NO_MASKS, 50.0), 50.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    free = analyze(cantilever(), load).displacements[-1]
    propped = analyze(cantilever(props=[continuum.nodes[vertex]]), load).displacements[-1]
    result = analyze(cantilever(obstacles=[(centre, radius)]), load)
    assert result.ok
    # Onset: where the contact-free (linear) path first reaches the disc.
    expected = first_touch(continuum.nodes, free, edges, centre, radius)
    lo, hi, k = onset_bracket(result, 0)
    assert lo <= expected <= hi
    assert hi - lo <= result_onset_step(cantilever()) * (1 + 1e-9)
    # Kink: from the free direction to the propped one (the disc acts as a fulcrum).
    out = continuum.output_node
    before, after = result.path[k - 1] - result.path[0], result.path[-1] - result.path[k]
    assert angle(before, after) == pytest.approx(angle(free[out], propped[out]), abs=0.5)
    assert angle(before, after) > 150.0  # the tip goes back the way it came
    assert np.dot(after, before) < 0.0


def result_onset_step(scene):
    return scene.contact.onset_tol / scene.fidelity.load_steps


def test_fig5b_two_discs_make_a_kink():
    """The fulcrum disc sends the tip back up until it meets a second disc above it."""
    load, radius = Design(NO_MASKS, 50.0), 50.0
    continuum, edges, v1, c1 = _lever_setup(0.01, radius)
    x = continuum.nodes
    v2 = int(np.argmin(np.abs(x[:, 0] - 33.78) + np.abs(x[:, 1] - 4.75)))
    free = analyze(cantilever(), load).displacements[-1]
    prop1 = analyze(cantilever(props=[x[v1]]), load).displacements[-1]
    prop2 = analyze(cantilever(props=[x[v1], x[v2]]), load).displacements[-1]
    lam1 = first_touch(x, free, edges, c1, radius)
    # Put disc 2 where the rising tip vertex is at lam = 0.63 on the propped path.
    base = x + lam1 * (free - prop1)
    c2 = base[v2] + 0.63 * prop1[v2] + [0.0, radius]
    lam2 = first_touch(base, prop1, edges, c2, radius, lo=lam1)
    result = analyze(cantilever(obstacles=[(c1, radius), (c2, radius)]), load)
    assert result.ok
    lo1, hi1, k1 = onset_bracket(result, 0)
    lo2, hi2, k2 = onset_bracket(result, 1)
    step = result_onset_step(cantilever())
    assert lo1 <= lam1 <= hi1 and hi1 - lo1 <= step * (1 + 1e-9)
    # lam2 comes from the roller model of disc 1, which ignores its curvature: allow a step.
    assert lo2 - step <= lam2 <= hi2 + step
    out = continuum.output_node
    rising, stopped = result.path[k2 - 1] - result.path[k1], result.path[-1] - result.path[k2]
    assert angle(rising, stopped) == pytest.approx(angle(prop1[out], prop2[out]), abs=1.0)
    assert angle(rising, stopped) > 10.0
    assert active_discs(result)[-1].all()  # several discs active at once


# -- equilibrium, penetration, special contact situations -------------------------------------------


def _equilibrium_errors(result, scene, design):
    system, continuum = build_system(scene, design)
    fixed = continuum.fixed.ravel()
    errors = []
    for lam, d, level in zip(result.load_factors, result.displacements, result.contact):
        u = d.ravel()
        support = (internal_forces(system, u) - lam * system.f_ext)[fixed].reshape(-1)
        sums = np.zeros(2)
        dofs = np.flatnonzero(fixed)
        np.add.at(sums, dofs % 2, support)
        applied = lam * system.f_ext.reshape(-1, 2).sum(axis=0)
        on_discs = level.force.sum(axis=0)
        scale = max(np.linalg.norm(applied), np.linalg.norm(on_discs), 1.0)
        errors.append(np.linalg.norm(applied + sums - on_discs) / scale)
    return np.array(errors)


def test_global_equilibrium_at_every_level_with_large_deformation():
    load, radius = Design(NO_MASKS, 400.0), 10.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    below = continuum.nodes[np.argmin(np.abs(continuum.nodes[:, 0] - 18.19) + np.abs(continuum.nodes[:, 1] + 0.25))]
    obstacles = [(centre, radius), (below - [0.0, 0.7 + 5.0], 5.0)]  # touched at about 0.6
    # Tight Newton tolerance, so that what is left is the consistency of the contact forces.
    scene = cantilever(obstacles=obstacles, nonlinear=True, fidelity={"load_steps": 10, "residual_tol": 1e-12})
    result = analyze(scene, load)
    assert result.ok and active_discs(result).any(axis=0).all()
    assert _equilibrium_errors(result, scene, load).max() < 1e-8


def test_penetration_within_tolerance_at_every_level():
    load, radius = Design(NO_MASKS, 400.0), 10.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    scene = cantilever(obstacles=[(centre, radius), ((25.0, -12.0), 3.0)], nonlinear=True)
    result = analyze(scene, load)
    delta = scene.contact.penetration_tol * scene.cell_radius
    assert result.ok
    for d, level in zip(result.displacements, result.contact):
        assert level.max_penetration <= delta
        for disc in scene.obstacle_array:
            assert min_gap(continuum.nodes + d, edges, disc[:2], disc[2]) >= -delta * (1 + 1e-9)


def test_grazing_contact_settles():
    """The tip corner passes a disc at a tangent: contact opens, then closes, no chattering."""
    continuum, edges = beam_geometry()
    x = continuum.nodes
    scene = cantilever(load_point=(34.64, 4.25))
    load = Design(NO_MASKS, 20.0)
    u1 = analyze(scene, load).displacements[-1]
    corner = int(np.argmin(np.abs(x[:, 0] - 34.64) + np.abs(x[:, 1] - 4.25)))
    path = u1[corner] / np.linalg.norm(u1[corner])
    side = np.array([-path[1], path[0]]) * np.sign(-path[1])  # perpendicular, pointing away (+x)
    radius = 2.0
    delta = scene.contact.penetration_tol
    centre = x[corner] + 0.45 * u1[corner] + side * (radius - 2 * delta)  # grazes by 2 tolerances
    result = analyze(cantilever(load_point=(34.64, 4.25), obstacles=[(centre, radius)], steps=10), load)
    assert result.ok
    active = active_discs(result)[:, 0]
    runs = np.count_nonzero(np.diff(active.astype(int)) == 1)
    assert active.any() and runs == 1 and not active[-1]  # touched once, released once
    assert max(level.max_penetration for level in result.contact) <= delta
    assert len(result.load_factors) <= 3 * 10


def test_contact_touching_in_the_first_increment():
    scene0 = cantilever()
    delta = scene0.contact.penetration_tol
    continuum, edges, vertex, centre = _lever_setup(2 * delta, 20.0)
    result = analyze(cantilever(obstacles=[(centre, 20.0)]), Design(NO_MASKS, 50.0))
    assert result.ok
    lo, hi, k = onset_bracket(result, 0)
    assert k == 1 and hi <= result_onset_step(scene0) * (1 + 1e-9)
    assert all(level.max_penetration <= delta for level in result.contact)


@pytest.mark.parametrize("factor", [0.1, 0.02])
def test_smallest_disc_cannot_slip_through_the_boundary(factor):
    """A design mask at the smallest radius, r = 0.1 mm, with a disc f r (10 and 2 um)."""
    continuum, edges = beam_geometry()
    x = continuum.nodes
    e = int(np.argmin(np.abs(0.5 * (x[edges[:, 0], 0] + x[edges[:, 1], 0]) - 27.28)
                      + 10 * (0.5 * (x[edges[:, 0], 1] + x[edges[:, 1], 1]) > 0.1)))
    a, b = x[edges[e]]
    t = (b - a) / np.linalg.norm(b - a)
    radius = 0.1 * factor
    centre = 0.5 * (a + b) + np.array([t[1], -t[0]]) * (radius + 0.05)
    scene = cantilever(load_point=TIP)
    delta = scene.contact.penetration_tol
    for steps in (10, 1):  # one increment moves the edge 40 x past the disc without contact
        result = analyze(scene.with_changes(fidelity={"load_steps": steps}), Design([[*centre, 0.1, 1, factor]], 200.0))
        assert result.ok, result.reason
        assert active_discs(result)[-1, 0]
        for d in result.displacements:
            assert min_gap(x + d, edges, centre, radius) >= -delta * (1 + 1e-9)
            assert not inside(x + d, edges, centre)


def test_unreachable_discs_are_pruned_with_bitwise_the_same_path(monkeypatch):
    far = [((200.0 + 20.0 * k, 300.0), 5.0) for k in range(30)]  # beyond any reach of the beam
    design = Design(NO_MASKS, 300.0)
    off = analyze(cantilever(nonlinear=True, mode="off"), design)
    auto = analyze(cantilever(obstacles=far, nonlinear=True), design)
    assert auto.ok and auto.effects["contact"] is False and auto.timings["contact"] == 0.0
    monkeypatch.setattr(contact_module, "PRUNE", False)  # every disc, every pair, no broad phase
    unpruned = analyze(cantilever(obstacles=far, nonlinear=True), design)
    assert unpruned.effects["contact"] is True and unpruned.timings["contact"] > 0.0
    for result in (auto, unpruned):
        assert result.path.tobytes() == off.path.tobytes()
        assert result.displacements.tobytes() == off.displacements.tobytes()
        assert result.newton_iterations == off.newton_iterations
    # What the pruning saves in time is measured by benchmarks/bench_pruning.py.


def test_broad_phase_widens_when_its_bound_is_exceeded(monkeypatch):
    load, radius = Design(NO_MASKS, 50.0), 50.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    reference = analyze(cantilever(obstacles=[(centre, radius)]), load)
    monkeypatch.setattr(contact_module, "STRETCH_BOUND", -1.0)  # bound 0: no motion allowed
    narrow = analyze(cantilever(obstacles=[(centre, radius)], mode="on", contact={"reach_margin": 0.0}), load)
    assert narrow.ok and active_discs(narrow).any()
    np.testing.assert_allclose(narrow.path[-1], reference.path[-1], atol=1e-9)


# -- Hertz ---------------------------------------------------------------------------------------------


def test_hertz_line_contact_half_width_and_peak_pressure():
    """A rigid cylinder (R = 60 mm) pushed 0.3 mm into a 69 x 36 mm block, bottom fixed.

    Plane strain, rigid indenter: a = 2 sqrt(P R / (pi E*)), p0 = 2 P / (pi a), with
    E* = E / (1 - nu^2) and P the measured force per unit thickness; a/R = 0.06.
    """
    nx, ny, radius, depth = 40, 24, 60.0, 0.3
    width = nx * np.sqrt(3.0)
    scene = Scene.from_mapping({
        "domain": {"cells_x": nx, "cells_y": ny, "cell_radius": 1.0},
        "supports": [{"box": [-1, -1, width + 1, 0.3], "fix": "xy"}],
        "input": {"point": [0.0, 0.0]}, "output": {"point": [width, 0.0]},
        "smoothing": {"passes": 1, "remove_unaffected_cells": False},  # one pass flattens the top
        "effects": {"geometric_nonlinearity": False, "contact": "on"},
        "fidelity": {"load_steps": 4, "residual_tol": 1e-6},
    })
    continuum, _ = build_continuum(scene, NO_MASKS)
    x = continuum.nodes
    top = np.flatnonzero(x[:, 1] > x[:, 1].max() - 0.3)
    centre = (width / 2, x[:, 1].max() + radius + 0.002)
    scene = scene.with_changes(obstacles=(Obstacle(centre, radius),))
    motion = DiscMotion(np.array([0.0, 1.0]), np.array([[[0.0, 0.0]], [[0.0, -depth]]]))
    system, continuum = build_system(scene, Design(NO_MASKS, 0.0), motion)
    stepped = step_loads(system, scene, time.monotonic() + 60, ContactStepping())
    assert stepped.status is Status.CONVERGED, stepped.reason
    displacements, history = stepped.displacements, stepped.history
    # Nodal contact forces from equilibrium (free top nodes: f_contact = -f_int), not from the term.
    force = internal_forces(system, displacements[-1]).reshape(-1, 2)[top]
    order = np.argsort(x[top, 0])
    s, f = x[top, 0][order] - centre[0], -force[order, 1]  # the disc pushes down: f > 0 where touched
    pressure = f / (np.gradient(s) * scene.thickness)
    P = f.sum() / scene.thickness
    assert P == pytest.approx(history[-1].force[0, 1] / scene.thickness, rel=1e-8)
    E_star = scene.E / (1 - scene.nu**2)
    a_hertz = 2 * np.sqrt(P * radius / (np.pi * E_star))
    p0_hertz = 2 * P / (np.pi * a_hertz)
    touched = pressure > 1e-3 * pressure.max()
    assert touched.sum() >= 7
    # Fit p^2 = p0^2 (1 - s^2 / a^2) to the nodal pressures.
    c0, c1 = np.linalg.lstsq(np.column_stack([np.ones(touched.sum()), s[touched] ** 2]),
                             pressure[touched] ** 2, rcond=None)[0]
    a_fit, p0_fit = np.sqrt(-c0 / c1), np.sqrt(c0)
    assert a_fit == pytest.approx(a_hertz, rel=0.05)
    assert p0_fit == pytest.approx(p0_hertz, rel=0.05)
    assert max(level.max_penetration for level in history) <= scene.contact.penetration_tol


# -- statuses and robustness ---------------------------------------------------------------------------


def test_augmentation_cap_gives_contact_not_converged():
    load, radius = Design(NO_MASKS, 50.0), 50.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    scene = cantilever(obstacles=[(centre, radius)], contact={"max_augmentations": 1},
                       limits={"max_cutbacks": 2})
    result = analyze(scene, load)
    assert result.status is Status.CONTACT_NOT_CONVERGED
    assert "augmentations" in result.reason and np.all(np.isfinite(result.path))
    assert result.load_factors[-1] < expected_onset_upper_bound(result)


def expected_onset_upper_bound(result):
    return 0.2  # the lever touches at 0.154


def test_persistent_flipping_gives_contact_chattering(monkeypatch):
    monkeypatch.setattr(contact_module.ContactTerm, "recheck", lambda self, u, state: 1 if state.frozen else 0)
    load, radius = Design(NO_MASKS, 300.0), 50.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    scene = cantilever(obstacles=[(centre, radius)], nonlinear=True,
                       contact={"freeze_after": 1}, limits={"max_cutbacks": 2})
    result = analyze(scene, load)
    assert result.status is Status.CONTACT_CHATTERING
    assert np.all(np.isfinite(result.path))


def test_solver_never_raises_hangs_or_returns_nan_under_contact():
    load_point, radius = (17.3, 4.75), 2.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    crushing = analyze(cantilever(obstacles=[(centre, radius)], nonlinear=True), Design(NO_MASKS, 2e5))
    assert crushing.status not in (Status.CONVERGED, Status.INTERNAL_ERROR) and crushing.reason
    assert np.all(np.isfinite(crushing.path)) and np.all(np.isfinite(crushing.displacements))
    timed_out = analyze(cantilever(obstacles=[(centre, radius)], nonlinear=True), Design(NO_MASKS, 300.0), deadline=0.0)
    assert timed_out.status is Status.TIMEOUT
    small = Scene.from_yaml("configs/scenes/small.yaml")
    rng = np.random.default_rng(11)
    for _ in range(6):
        m = 4
        masks = np.column_stack([rng.uniform(0, 17, m), rng.uniform(0, 12, m), rng.uniform(0.5, 3.0, m),
                                 np.ones(m), rng.uniform(0.0, 0.5, m)])
        result = analyze(small, Design(masks, rng.uniform(-500, 500)), deadline=20.0)
        assert result.status is not Status.INTERNAL_ERROR, result.reason
        assert np.all(np.isfinite(result.path))
        if result.contact:
            assert len(result.contact) == len(result.load_factors)


def test_result_reports_contact_history_and_effects():
    load, radius = Design(NO_MASKS, 50.0), 50.0
    continuum, edges, vertex, centre = _lever_setup(0.3, radius)
    result = analyze(cantilever(obstacles=[(centre, radius), ((300.0, 300.0), 1.0)]), load)
    ran = {k: result.effects[k] for k in ("geometric_nonlinearity", "contact", "friction")}
    assert result.ok and ran == {"geometric_nonlinearity": False, "contact": True, "friction": False}
    assert len(result.contact) == len(result.load_factors)
    first = result.contact[0]
    assert not first.active.any() and first.max_penetration == 0.0
    last = result.contact[-1]
    assert last.active.tolist() == [True, False] and last.stick.tolist() == [2, 0]  # frictionless: sliding
    assert last.force[0, 1] < 0.0 and last.force[1].tolist() == [0.0, 0.0]  # the beam pushes the disc down
    assert result.timings["contact"] > 0.0


# -- slow: an independent solution method, and the paper scene ---------------------------------------


def _semismooth_residual(system, u, lam, level, state):
    """Evaluate at (u, lam): the equilibrium residual, the contact data and the AC merit.

    The merit is the norm of (r, w g on active pairs, w lam / eps on open ones): the
    residual of the semismooth system, zero exactly at its solution.
    """
    from solver.mechanics.newton import evaluate

    term = system.contact
    state.lam_n, state.load_factor = lam, level
    ev = evaluate(system, u, level, state)
    c = state.last
    rows = np.where(c.active, term.w * c.gap, term.w * lam / term.pair_eps)
    return ev, c, np.sqrt(ev.residual @ ev.residual + rows @ rows)


def _monolithic_alart_curnier(system, scene, max_iterations=40, max_halvings=30):
    """Semismooth Newton on (u, lam) at the nominal levels, with a backtracking line search.

    Active pairs add the rows g = 0 (scaled by w), open pairs have lam = 0; the same
    kernels give the contact tangent d(-w p dg/du)/du with p = lam - eps g. The full step
    switches the active set back and forth on paper designs (the last step of a level
    cycles), so each step is halved until the merit of `_semismooth_residual` falls
    (Armijo, 1e-4): the usual globalisation of a semismooth Newton method.
    """
    from scipy.sparse import bmat, csr_matrix
    from scipy.sparse.linalg import splu

    term, layout = system.contact, system.layout
    term.bind(layout)
    free, g2f = layout.free, layout.global_to_free
    tol = scene.fidelity.residual_tol * max(np.linalg.norm(system.f_ext), 1.0)
    u, lam, state = np.zeros(layout.ndof), np.zeros(term.npairs), term.initial_state()
    factorizations, n = 0, scene.fidelity.load_steps
    for k in range(1, n + 1):
        ev, c, merit = _semismooth_residual(system, u, lam, k / n, state)
        for _ in range(max_iterations):
            on = np.flatnonzero(c.active)
            if np.linalg.norm(ev.residual) <= tol and np.all(np.abs(c.gap[on]) <= 1e-9):
                break
            nq = np.column_stack([1 - c.xi, 1 - c.xi, c.xi, c.xi]) * np.tile(c.normal, (1, 2))
            cols = g2f[term.edge_dofs[term.pair_edge[on]]].ravel()
            rows = np.repeat(np.arange(len(on)), 4)
            vals = (term.w[on, None] * nq[on]).ravel()
            B = csr_matrix((vals[cols >= 0], (rows[cols >= 0], cols[cols >= 0])), shape=(len(on), len(free)))
            A = bmat([[layout.matrix(ev.data), -B.T], [B, None]], format="csc")
            factorizations += 1
            step = splu(A, permc_spec="COLAMD").solve(-np.concatenate([ev.residual, term.w[on] * c.gap[on]]))
            du, dlam = np.zeros(layout.ndof), -lam
            du[free] = step[: len(free)]
            dlam[on] += lam[on] + step[len(free):]
            for halving in range(max_halvings):
                alpha = 0.5**halving
                trial = _semismooth_residual(system, u + alpha * du, lam + alpha * dlam, k / n, state)
                if trial[2] <= (1.0 - 1e-4 * alpha) * merit:
                    break
            else:
                raise AssertionError("the monolithic reference found no descent")
            u, lam = u + alpha * du, lam + alpha * dlam
            ev, c, merit = trial
        else:
            raise AssertionError("the monolithic reference did not converge")
    return u, factorizations


def _paper_design(seed, trial):
    rng = np.random.default_rng(seed)
    for _ in range(trial + 1):
        m = 10
        masks = np.column_stack([rng.uniform(0, 43.3, m), rng.uniform(0, 38, m), rng.uniform(1.0, 6.0, m),
                                 rng.integers(0, 2, m), rng.uniform(0.0, 0.5, m)])
        load = rng.uniform(-2000, 2000)
    return Design(masks, load)


@pytest.mark.slow
def test_nested_uzawa_agrees_with_monolithic_alart_curnier():
    """Both solve the same discrete problem; the timings are the measurement of docs/contact.md."""
    continuum, edges, vertex, centre = _lever_setup(0.3, 50.0)
    paper = Scene.from_yaml("configs/scenes/paper2016.yaml")
    cases = [("lever", cantilever(obstacles=[(centre, 50.0)]), Design(NO_MASKS, 50.0), 1e-7)]
    cases += [(f"paper {s}/{t}", paper, _paper_design(s, t), 1e-4) for s, t in ((0, 9), (1, 12), (1, 21))]
    for name, scene, design, agreement in cases:
        scene = scene.with_changes(contact={"onset_tol": 1.0})  # the same (nominal) levels for both
        uzawa, _ = build_system(scene, design)
        t0 = time.perf_counter()
        stepped = step_loads(uzawa, scene, time.monotonic() + 60, ContactStepping())
        t_uzawa = time.perf_counter() - t0
        assert stepped.status is Status.CONVERGED, stepped.reason
        displacements, iterations = stepped.displacements, stepped.iterations
        reference, _ = build_system(scene, design)
        t0 = time.perf_counter()
        u_ac, factorizations = _monolithic_alart_curnier(reference, scene)
        t_ac = time.perf_counter() - t0
        difference = np.linalg.norm(u_ac - displacements[-1]) / np.linalg.norm(displacements[-1])
        print(f"{name}: nested Uzawa {iterations} iterations, {uzawa.factorizations} factorisations, "
              f"{t_uzawa:.3f} s; monolithic AC {factorizations} factorisations, {t_ac:.3f} s; "
              f"difference {difference:.1e}")
        assert difference < agreement


@pytest.mark.slow
def test_paper_scene_designs_with_contact_stay_sound():
    """Random paper-scene designs: statuses only, finite paths, equilibrium and penetration.

    The global balance error is the sum of the free residual's components, so it scales
    with the Newton tolerance (here 1.1e-6 at the default 1e-6, 2.4e-10 at 1e-10); with a
    tight tolerance what is left to test is that the recorded disc forces are the ones
    the converged state carries.
    """
    scene = Scene.from_yaml("configs/scenes/paper2016.yaml").with_changes(fidelity={"residual_tol": 1e-10})
    delta = scene.contact.penetration_tol * scene.cell_radius
    touched = 0
    for trial in range(40):
        design = _paper_design(2, trial)
        result = analyze(scene, design)
        assert result.status is not Status.INTERNAL_ERROR, result.reason
        assert np.all(np.isfinite(result.path))
        if not result.contact:
            continue
        assert all(level.max_penetration <= delta for level in result.contact)
        if result.ok and active_discs(result).any():
            touched += 1
            assert _equilibrium_errors(result, scene, design).max() < 1e-8
    assert touched >= 3
