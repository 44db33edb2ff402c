"""Self-contact between boundary segments: kernels, tangent, pair rules, pruning, physics.

References come from outside the self-contact code: finite differences, the rigid-disc
contact of ``solver.contact.discs`` (a very large disc is a flat), the elastic internal
forces of ``solver.mechanics.assembly`` (reactions, for equilibrium), and segment intersections
written out here.
"""

import time

import numpy as np
import pytest

import solver.contact._self_contact_kernels as kernels
import solver.contact.self_contact as sc
from solver import Design, Scene, Status, analyze
from solver.analysis import PHASES
from solver.contact.discs import contact_term, idle_contact_term
from solver.geometry.continuum import Continuum
from solver.geometry.elements import build_element_geometry
from solver.mechanics.assembly import assemble, dof_layout
from solver.mechanics.material import lame
from solver.mechanics.newton import System
from solver.stepping.contact_stepping import ContactStepping
from solver.stepping.loop import step_loads

from tests.hard.hardcase import cell_index, sculpted
from tests.helpers import central_difference_tangent, crossing_segments


# -- meshes and scenes -----------------------------------------------------------------------


def rect_block(nx, ny, width, height, x0=0.0, y0=0.0):
    """Rectangular cells with a mid-side node on top and bottom (6 nodes, counter-clockwise)."""
    xs = np.linspace(x0, x0 + width, 2 * nx + 1)
    ys = np.linspace(y0, y0 + height, ny + 1)
    gx, gy = np.meshgrid(xs, ys)
    nodes = np.column_stack([gx.ravel(), gy.ravel()])
    at = lambda i, j: j * (2 * nx + 1) + i  # noqa: E731
    cells = [[at(2 * c + 2, j + 1), at(2 * c + 1, j + 1), at(2 * c, j + 1), at(2 * c, j), at(2 * c + 1, j),
              at(2 * c + 2, j)] for j in range(ny) for c in range(nx)]
    return nodes, np.array(cells)


def join(*blocks):
    nodes, cells, offset = [], [], 0
    for n, c in blocks:
        nodes.append(n)
        cells.append(c + offset)
        offset += len(n)
    return np.vstack(nodes), np.vstack(cells)


def settings_scene(mu=0.0, steps=10, self_contact="on"):
    """A scene that only carries the material, effects and contact settings."""
    return Scene.from_mapping({
        "domain": {"cells_x": 2, "cells_y": 2, "cell_radius": 1.0},
        "supports": [{"box": [-10.0, -10.0, 10.0, 10.0], "fix": "xy"}],
        "input": {"point": [0.0, 0.0], "direction": [0.0, 1.0]},
        "output": {"point": [0.0, 0.0]},
        "effects": {"geometric_nonlinearity": True, "friction": mu, "self_contact": self_contact},
        "fidelity": {"load_steps": steps},
    })


def run_custom(nodes, cells, fixed, f_ext, scene, discs=np.zeros((0, 3)), with_self=True, motion=None):
    """Drive the contact load stepping on a hand-made continuum (what analyze does);
    ``motion`` (a DiscMotion) moves the discs with the load factor."""
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells, fixed, 0, 0, 0.0)
    geometry = build_element_geometry(nodes, cells, scene.fidelity.quadrature, scene.fidelity.gradient_correction)
    mu, lam = lame(scene.E, scene.nu)
    layout = dof_layout(cells, fixed)
    if len(discs):
        term, reason = contact_term(scene, continuum, discs, f_ext, motion=motion)
        assert not reason
    else:
        term = idle_contact_term(scene, continuum, discs)
    system = System(layout, geometry.dNdX, geometry.weights * scene.thickness, mu, lam, True, f_ext, nodes,
                    term, dict.fromkeys(PHASES, 0.0))
    system.self_contact = sc.self_contact_term(scene, continuum) if with_self else None
    path = step_loads(system, scene, time.monotonic() + 60.0, ContactStepping())
    disps = np.array([d.reshape(-1, 2) for d in path.displacements])
    return system, np.array(path.factors), disps, path.status, path.reason, path.history


def reactions(system, u):
    """Elastic internal forces at the fixed dofs (N), from the element assembly alone."""
    f_int = assemble(system.layout, u, system.dNdX, system.weights, system.mu, system.lam, True)[1]
    fixed = np.ones(len(f_int), dtype=bool)
    fixed[system.layout.free] = False
    return np.where(fixed, f_int, 0.0)


def cshape(mode="auto", load=60.0, mu=0.0, steps=5, contact="auto"):
    """A honeycomb C open to the right (arms two cells thick, slit three rows), clamped at
    the left; a downward load at the upper arm's tip closes the slit."""
    scene = Scene.from_mapping({
        "domain": {"cells_x": 16, "cells_y": 7, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.1, 20.0], "fix": "xy"}],
        "input": {"point": [26.0, 9.25], "direction": [0.0, -1.0]},
        "output": {"point": [26.0, 9.25]},
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": True, "contact": contact, "friction": mu, "self_contact": mode},
        "fidelity": {"load_steps": steps},
    })
    row, col = cell_index(scene.mesh)
    keep = (row <= 1) | (row >= 5) | (col <= 3)
    return scene, sculpted(scene, keep, load)


# -- kernels ----------------------------------------------------------------------------------


def _random_term(seed, mu):
    """Two facing strips pushed into each other with random perturbations and multipliers."""
    rng = np.random.default_rng(seed)
    nodes, cells = join(rect_block(6, 1, 6.0, 1.0), rect_block(5, 1, 6.0, 1.0, x0=0.3, y0=1.05))
    fixed = np.zeros((len(nodes), 2), dtype=bool)
    fixed[:3] = True
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells, fixed, 0, 0, 0.0)
    term = sc.self_contact_term(settings_scene(mu=mu), continuum)
    layout = dof_layout(cells, fixed)
    term.bind(layout)
    u = 0.02 * rng.standard_normal(nodes.shape)
    u[nodes[:, 1] > 1.02, 1] -= 0.1  # the upper strip presses 0.05 mm into the lower one
    u[fixed] = 0.0
    u = u.ravel()
    state = term.search(term.initial_state(), np.zeros_like(u), u)
    state.eligible[:] = True
    ev = term.evaluate(u, state)
    assert ev.active.sum() >= 6
    state.lam_n[:] = ev.active * 50.0 * rng.random(len(state.keys))
    state.anchored[:] = ev.active
    state.xi0[:] = ev.xi - 0.05 * rng.standard_normal(len(state.keys))
    state.lam_t[:] = rng.choice([0.0, 3.0], len(state.keys)) * mu * np.maximum(ev.pressure, 1.0)
    return term, layout, state, u


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_self_contact_kernels_match_their_numpy_twins(mu):
    term, layout, state, u = _random_term(seed=1, mu=mu)
    for frozen in (False, True):
        if frozen:
            state.mode[:] = np.random.default_rng(2).integers(0, 3, len(state.keys))
            state.fmode[:] = np.random.default_rng(3).integers(0, 3, len(state.keys))
        a = term.evaluate(u, state, use_numba=True)
        b = term.evaluate(u, state, use_numba=False)
        assert a.friction == (mu > 0.0)
        np.testing.assert_allclose(a.force, b.force, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.matrix.toarray(), b.matrix.toarray(), rtol=1e-12, atol=1e-7)
        assert a.energy == pytest.approx(b.energy, rel=1e-12)
        for name in ("gap", "xi", "pressure", "tau", "trial"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)
        assert np.array_equal(a.active, b.active) and np.array_equal(a.slip, b.slip)
        if mu > 0.0 and not frozen:
            assert a.slip.any() and (a.active & ~a.slip).any(), "both stick and slip must be exercised"


def test_crossing_kernel_matches_a_written_out_intersection():
    rng = np.random.default_rng(4)
    x = rng.random((40, 2)) * 3.0
    edges = np.column_stack([np.arange(0, 40, 2), np.arange(1, 40, 2)])
    i, j = np.triu_indices(len(edges), 1)
    depth = np.zeros(len(i))
    kernels.crossing_depths(x, edges, i, j, depth)
    expected = crossing_segments_pairs(x, edges, i, j)
    assert np.array_equal(depth > 0.0, expected) and expected.any()


@pytest.mark.parametrize("sin_tilt, strict, tolerant", [(1e-3, 1, 0), (0.1, 2, 2)])
def test_the_written_out_crossing_check_leaves_out_only_penetration_deep_crossings(sin_tilt, strict, tolerant):
    """A square tilted about a point of its bottom edge into the square below it: at
    sin 1e-3 an end point moved by 1e-4 mm undoes the crossing (below 1e-3 of the 0.5 mm
    median edge), at sin 0.1 it takes 0.01 mm; the tolerant check keeps only deep crossings."""
    lower = rect_block(1, 1, 1.0, 1.0)
    nodes, cells = rect_block(1, 1, 1.0, 1.0, x0=0.25, y0=1.0)
    c = np.sqrt(1.0 - sin_tilt**2)
    rel = nodes - [0.6, 1.0]
    upper = np.column_stack([c * rel[:, 0] + sin_tilt * rel[:, 1], -sin_tilt * rel[:, 0] + c * rel[:, 1]]) + [0.6, 1.0]
    both_nodes, both_cells = join(lower, (upper, cells))
    still = np.zeros((1,) + both_nodes.shape)
    assert crossing_segments(both_nodes, both_cells, still)[0] == strict
    assert crossing_segments(both_nodes, both_cells, still, depth_fraction=1e-3)[0] == tolerant


def _shaken_boundary(seed, amplitude):
    """The C's continuum with its slit closed (the upper arm moved down onto the lower
    one) and every node moved at random by ~``amplitude`` (mm): many near pairs and
    crossings of all kinds, for the grid kernels to find the same as their twins."""
    from solver.geometry.continuum import build_continuum

    scene, design = cshape()
    continuum, _ = build_continuum(scene, design.masks)
    boundary = sc.boundary_loops(continuum.nodes, continuum.cells)
    x = continuum.nodes.copy()
    arms = x[:, 0] > 8.0  # right of the C's spine
    upper = arms & (x[:, 1] > 4.5)
    slit = x[upper, 1].min() - x[arms & ~upper, 1].max()
    x[upper, 1] -= slit
    x += amplitude * np.random.default_rng(seed).standard_normal(x.shape)
    return continuum.nodes, boundary, x


@pytest.mark.parametrize("seed, amplitude, radius", [(11, 0.05, 0.25), (12, 0.2, 0.5), (13, 0.5, 2.0)])
def test_grid_pair_search_matches_its_numpy_twin(seed, amplitude, radius):
    reference, boundary, x = _shaken_boundary(seed, amplitude)
    keys = sc.candidate_keys(boundary, reference, x, radius, 1e-3, 2.5)
    s, m = sc.near_pairs(boundary, x, radius)
    ok = sc.candidate_rule(boundary, reference, s, m, 1e-3, 2.5)
    expected = np.sort(s[ok] * len(boundary.edges) + m[ok])
    assert len(expected) > 10 and np.array_equal(keys, expected)
    # and the brute force over all (node, edge) pairs agrees with both
    s_all = np.repeat(boundary.nodes, len(boundary.edges))
    m_all = np.tile(np.arange(len(boundary.edges)), len(boundary.nodes))
    a, b = boundary.edges[m_all, 0], boundary.edges[m_all, 1]
    _, dist = sc._line_gap_and_distance(x, s_all, a, b)
    close = (dist <= radius) & (s_all != a) & (s_all != b)
    close[close] = sc.candidate_rule(boundary, reference, s_all[close], m_all[close], 1e-3, 2.5)
    assert np.array_equal(keys, np.sort(s_all[close] * len(boundary.edges) + m_all[close]))


@pytest.mark.parametrize("seed, amplitude", [(21, 0.05), (22, 0.2), (23, 1.0)])
def test_grid_crossing_search_matches_its_numpy_twin(seed, amplitude):
    _, boundary, x = _shaken_boundary(seed, amplitude)
    fast = sc.boundary_crossings(x, boundary.edges, 0.01, boundary.nodes)
    slow = sc.boundary_crossings_numpy(x, boundary.edges, 0.01)
    assert len(slow) > 5 and np.array_equal(fast, slow)
    # every pair found crosses by the written-out intersection test
    assert crossing_segments_pairs(x, boundary.edges, fast[:, 0], fast[:, 1]).all()


def test_step_fraction_kernel_matches_its_numpy_twin():
    reference, boundary, x0 = _shaken_boundary(31, 0.05)
    x1 = x0 + 0.4 * np.random.default_rng(32).standard_normal(x0.shape)
    keys = sc.candidate_keys(boundary, reference, x0, 1.0, 1e-3, 2.5)
    s, m = keys // len(boundary.edges), keys % len(boundary.edges)
    eligible = np.random.default_rng(33).random(len(keys)) < 0.8
    for cap in (0.01, 0.05, 0.2):
        fast = kernels.step_fraction(x0, x1, s, m, boundary.edges, eligible, cap)
        slow = sc.step_fraction_numpy(x0, x1, s, m, boundary.edges, eligible, cap)
        assert 0.0 < slow < 1.0 and fast == pytest.approx(slow, rel=1e-12)


def crossing_segments_pairs(x, edges, i, j):
    p, r = x[edges[i, 0]], x[edges[i, 1]] - x[edges[i, 0]]
    q, s = x[edges[j, 0]], x[edges[j, 1]] - x[edges[j, 0]]
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    t = ((q[:, 0] - p[:, 0]) * s[:, 1] - (q[:, 1] - p[:, 1]) * s[:, 0]) / denom
    v = ((q[:, 0] - p[:, 0]) * r[:, 1] - (q[:, 1] - p[:, 1]) * r[:, 0]) / denom
    return (t > 0) & (t < 1) & (v > 0) & (v < 1)


@pytest.mark.parametrize("mu, slip", [(0.0, None), (0.3, False), (0.3, True)])
def test_self_contact_tangent_matches_finite_differences_with_both_sides_moving(mu, slip):
    term, layout, state, u = _random_term(seed=5, mu=mu)
    if slip is not None:  # every anchored pair sticks (lam_t = 0) or slips (lam_t huge)
        state.lam_t[:] = 0.0 if not slip else 1e6
    ev = term.evaluate(u, state)
    state.mode[:] = np.where(ev.active, 1, 2)  # the tangent of a fixed active set
    if mu > 0.0:
        state.fmode[:] = np.where(ev.slip, 2, 1)
        assert ev.slip[ev.active].all() == bool(slip)
    free = layout.free
    K = ev.matrix.toarray()
    # both sides move: the acting pairs' slave nodes and master edges all have free dofs
    s, m = state.keys // term.ne, state.keys % term.ne
    on = ev.active
    assert np.any(nodes_free(layout, s[on])) and np.any(nodes_free(layout, term.boundary.edges[m[on], 0]))
    K_fd = central_difference_tangent(term, u, state, free, h=1e-6)
    assert np.abs(K - K_fd).max() < 1e-6 * np.abs(K).max()


def nodes_free(layout, nodes):
    return layout.global_to_free[2 * np.asarray(nodes)] >= 0


def test_self_contact_force_is_the_gradient_of_its_energy():
    term, layout, state, u = _random_term(seed=6, mu=0.0)
    ev = term.evaluate(u, state)
    state.mode[:] = np.where(ev.active, 1, 2)
    h = 1e-6
    grad = np.zeros(len(layout.free))
    for j, dof in enumerate(layout.free):
        up, um = u.copy(), u.copy()
        up[dof] += h
        um[dof] -= h
        grad[j] = (term.evaluate(up, state).energy - term.evaluate(um, state).energy) / (2 * h)
    force = ev.force[layout.free]
    assert np.abs(grad - force).max() < 1e-6 * np.abs(force).max()


def test_pair_forces_are_equal_and_opposite():
    """Each pair's force sums to zero and has no moment: the contact is internal."""
    term, layout, state, u = _random_term(seed=7, mu=0.3)
    ev = term.evaluate(u, state)
    x = term.reference + u.reshape(-1, 2)
    f = ev.force.reshape(-1, 2)
    assert np.abs(f.sum(axis=0)).max() < 1e-9 * np.abs(f).max()
    moment = np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0])
    assert abs(moment) < 1e-9 * np.abs(f).max() * np.abs(x).max()


# -- pair rules -------------------------------------------------------------------------------


def test_neighbours_and_touching_at_rest_are_never_candidates():
    nodes, cells = rect_block(4, 1, 4.0, 1.0)
    boundary = sc.boundary_loops(nodes, cells)
    edges = boundary.edges
    s = np.repeat(boundary.nodes, len(edges))
    m = np.tile(np.arange(len(edges)), len(boundary.nodes))
    ok = sc.candidate_rule(boundary, nodes, s, m, 1e-3, 2.5)
    # A node and the two edges of either of its neighbours along the boundary are excluded.
    for node, edge, keep in zip(s, m, ok):
        a, b = edges[edge]
        steps = min(boundary_steps(boundary, node, a), boundary_steps(boundary, node, b))
        if steps <= sc.NEIGHBOUR_STEPS:
            assert not keep
    # A single strip 1 mm thick: its top nodes are behind its bottom edges. Within the
    # behind radius they are never candidates; farther ones are never eligible (deeper
    # than the depth limit behind the edge's line).
    top = nodes[s, 1] > 0.5
    bottom_edge = (nodes[edges[m, 0], 1] < 0.5) & (nodes[edges[m, 1], 1] < 0.5)
    mid = 0.5 * (nodes[edges[m, 0]] + nodes[edges[m, 1]])
    near = np.linalg.norm(nodes[s] - mid, axis=1) < 2.5 - 0.5
    assert (top & bottom_edge & near).any() and not ok[top & bottom_edge & near].any()
    assert 1.0 > sc.DEPTH_CELLS  # the strip is thicker than the depth limit
    # Two parts touching at rest (a zero gap) never pair up, so nothing starts penetrated.
    n2, c2 = join(rect_block(2, 1, 2.0, 1.0), rect_block(2, 1, 2.0, 1.0, y0=1.0))
    b2 = sc.boundary_loops(n2, c2)
    lower_top = np.flatnonzero((np.abs(n2[:, 1] - 1.0) < 1e-12) & (np.arange(len(n2)) < len(n2) // 2))
    upper_bottom_edges = np.flatnonzero(np.all(np.abs(n2[b2.edges, 1] - 1.0) < 1e-12, axis=1)
                                        & (b2.edges[:, 0] >= len(n2) // 2))
    ss, mm = np.repeat(lower_top, len(upper_bottom_edges)), np.tile(upper_bottom_edges, len(lower_top))
    assert len(ss) and not sc.candidate_rule(b2, n2, ss, mm, 1e-3, 2.5).any()


def boundary_steps(boundary, i, j):
    if boundary.loop[i] != boundary.loop[j]:
        return 10**9
    d = abs(boundary.position[i] - boundary.position[j])
    return min(d, boundary.loop_length[i] - d)


def test_a_member_folding_onto_its_neighbour_finds_its_contact():
    """The C's upper arm folds onto the lower arm it is joined to: contact, no crossing."""
    off = analyze(*cshape("off"))
    on = analyze(*cshape("on"))
    assert off.ok and off.crosses_itself, "without self-contact the arms pass through each other"
    assert crossing_segments(off.nodes, off.cells, off.displacements[-1:])[0] > 0
    assert on.ok and not on.crosses_itself
    assert crossing_segments(on.nodes, on.cells, on.displacements).max() == 0
    assert on.touches_itself is not None and on.self_contact[-1].pairs > 0
    assert on.self_contact[-1].max_penetration <= 1e-3 * 1.0  # penetration_tol x cell radius
    assert on.effects["self_contact"] is True and off.effects["self_contact"] is False
    # the tip stops on the lower arm: it ends above where it passes through to without contact
    assert on.path[-1, 1] > off.path[-1, 1] + 0.5


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_auto_is_bitwise_on_with_self_contact_active(mu):
    auto, on = analyze(*cshape("auto", mu=mu)), analyze(*cshape("on", mu=mu))
    assert auto.ok and on.ok and auto.touches_itself is not None
    assert np.array_equal(auto.displacements, on.displacements)
    assert np.array_equal(auto.load_factors, on.load_factors)
    if mu > 0.0:
        assert auto.effects["friction"] and on.effects["friction"], "the self-contact friction kernel ran"


def test_auto_prunes_when_no_parts_can_meet():
    """A block held everywhere but at one top node: no pair is within the displacement bound."""
    nodes, cells = rect_block(4, 2, 4.0, 2.0)
    fixed = np.ones((len(nodes), 2), dtype=bool)
    free_node = np.argmin(np.linalg.norm(nodes - [2.0, 2.0], axis=1))
    fixed[free_node] = False
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells, fixed, 0, 0, 0.0)
    assert sc.self_contact_term(settings_scene(self_contact="auto"), continuum) is None
    assert sc.self_contact_term(settings_scene(self_contact="on"), continuum) is not None
    assert sc.self_contact_term(settings_scene(self_contact="off"), continuum) is None
    # Held at the bottom only, the block's top corners can swing onto its sides: no pruning.
    fixed[:, :] = False
    fixed[nodes[:, 1] < 1e-9] = True
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells, fixed, 0, 0, 0.0)
    assert sc.self_contact_term(settings_scene(self_contact="auto"), continuum) is not None


def test_a_term_that_never_touches_leaves_the_path_bitwise_unchanged():
    """The cantilever of the disc tests under a moderate load: the search finds no pair."""
    from tests.test_contact import cantilever

    design = Design(np.zeros((0, 5)), 100.0)
    base = cantilever(nonlinear=True)
    off = analyze(base.with_changes(effects={"self_contact": "off"}), design)
    auto = analyze(base, design)
    assert off.ok and auto.ok and auto.effects["self_contact"] is True
    assert np.array_equal(off.displacements, auto.displacements)
    assert all(level.pairs == 0 for level in auto.self_contact) and not auto.crosses_itself


# -- verification -----------------------------------------------------------------------------


def _strips(load, mirror):
    """Cantilever strips 20 x 1 mm (20 x 2 cells) clamped at x = 0, tip load towards y = 0.

    ``mirror``: the lower strip (top face at y = -0.2) and its mirror image, loaded
    +load / -load; else the lower strip alone against a rigid flat at y = 0 (a disc of radius
    1e5 mm).
    """
    lower = rect_block(20, 2, 20.0, 1.0, y0=-1.2)
    if mirror:
        upper = rect_block(20, 2, 20.0, 1.0, y0=0.2)
        nodes, cells = join(lower, upper)
    else:
        nodes, cells = lower
    fixed = np.zeros((len(nodes), 2), dtype=bool)
    fixed[np.abs(nodes[:, 0]) < 1e-9] = True
    f_ext = np.zeros(2 * len(nodes))
    tip = np.flatnonzero((np.abs(nodes[:, 0] - 20.0) < 1e-9) & (nodes[:, 1] < 0))
    f_ext[2 * tip + 1] = load / len(tip)
    if mirror:
        tip_up = np.flatnonzero((np.abs(nodes[:, 0] - 20.0) < 1e-9) & (nodes[:, 1] > 0))
        f_ext[2 * tip_up + 1] = -load / len(tip_up)
    return nodes, cells, fixed, f_ext


def test_two_strips_meet_on_the_symmetry_line_like_one_strip_on_a_rigid_flat():
    load = 0.5  # free tip deflection about 1.5 mm; the strips touch after 0.2 mm
    scene = settings_scene(steps=10)
    nodes, cells, fixed, f_ext = _strips(load, mirror=True)
    system, factors, disps, status, reason, _ = run_custom(nodes, cells, fixed, f_ext, scene)
    assert status is Status.CONVERGED, reason
    n1, c1, fx1, f1 = _strips(load, mirror=False)
    flat = np.array([[18.0, 1e5, 1e5]])  # sagitta over x = 10..20 mm below 3.2e-4 mm
    _, factors_r, disps_r, status_r, reason_r, history = run_custom(n1, c1, fx1, f1, scene, discs=flat,
                                                                   with_self=False)
    assert status_r is Status.CONVERGED, reason_r
    assert history[-1].active[0], "the reference strip must touch the flat"
    lower = np.arange(len(n1))
    x = nodes + disps[-1]
    mirror_key = {(round(px, 6), round(-py, 6)): i for i, (px, py) in enumerate(nodes)}
    upper = np.array([mirror_key[(round(px, 6), round(py, 6))] for px, py in nodes[lower]])
    assert np.all(upper >= len(n1))
    # Mirror symmetry of the pair, and the contact on the line y = 0, both to within the
    # contact tolerance of the two sides (delta = 1 um each): each side settles anywhere
    # within its penetration tolerance, and a pair whose trial pressure is at zero can act
    # on one side and not on its mirror image when round-off differs between them.
    delta = scene.contact.penetration_tol * scene.cell_radius
    np.testing.assert_allclose(x[upper, 1], -x[lower, 1], atol=2 * delta)
    assert abs(x[lower, 1].max()) < 2 * delta
    # the lower strip deforms as against the rigid flat: tip displacement within 1 %
    tip = np.argmax(n1[:, 0] + n1[:, 1])
    u_self, u_rigid = disps[-1][tip], disps_r[-1][tip]
    assert np.linalg.norm(u_self - u_rigid) < 0.01 * np.linalg.norm(u_rigid)
    # the force on the flat equals what the upper strip exerts on the lower one
    force_rigid = history[-1].force[0]
    r = reactions(system, disps[-1].ravel()).reshape(-1, 2)
    # Equilibrium of the lower strip alone: the force it exerts on the upper one.
    pushed = r[lower].sum(axis=0) + f_ext.reshape(-1, 2)[lower].sum(axis=0)
    assert abs(pushed[1] - force_rigid[1]) < 0.02 * abs(force_rigid[1])


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_global_equilibrium_with_self_contact(mu):
    """Support reactions balance the applied load (forces and moment): contact is internal."""
    scene, design = cshape("on", mu=mu)
    result = analyze(scene, design)
    assert result.ok and result.touches_itself is not None
    from solver.geometry.continuum import build_continuum

    continuum, _ = build_continuum(scene, design.masks)
    layout = dof_layout(continuum.cells, continuum.fixed)
    geometry = build_element_geometry(continuum.nodes, continuum.cells, scene.fidelity.quadrature,
                                      scene.fidelity.gradient_correction)
    mu_l, lam_l = lame(scene.E, scene.nu)
    applied = np.zeros(2)
    applied += design.load * np.asarray(scene.input_direction)
    for level in range(1, len(result.load_factors)):
        u = result.displacements[level].ravel()
        f_int = assemble(layout, u, geometry.dNdX, geometry.weights * scene.thickness, mu_l, lam_l, True)[1]
        fixed = np.ones(len(f_int), dtype=bool)
        fixed[layout.free] = False
        r = np.where(fixed, f_int, 0.0).reshape(-1, 2)
        x = continuum.nodes + result.displacements[level]
        lf = result.load_factors[level]
        force = lf * applied + r.sum(axis=0)
        xi = x[continuum.input_node]
        moment = (xi[0] * lf * applied[1] - xi[1] * lf * applied[0]) + np.sum(x[:, 0] * r[:, 1] - x[:, 1] * r[:, 0])
        scale = abs(lf * design.load)
        assert np.abs(force).max() < 1e-6 * scale + 1e-6
        assert abs(moment) < 1e-6 * scale * np.abs(x).max() + 1e-5


def _free_residual(scene, design, result, level):
    """f_int - f_ext per node at a level, from the element assembly alone (N): the
    contact forces the continuum receives, up to sign, where nothing else acts."""
    from solver.geometry.continuum import build_continuum

    continuum, _ = build_continuum(scene, design.masks)
    layout = dof_layout(continuum.cells, continuum.fixed)
    geometry = build_element_geometry(continuum.nodes, continuum.cells, scene.fidelity.quadrature,
                                      scene.fidelity.gradient_correction)
    mu_l, lam_l = lame(scene.E, scene.nu)
    u = result.displacements[level].ravel()
    f_int = assemble(layout, u, geometry.dNdX, geometry.weights * scene.thickness, mu_l, lam_l, True)[1]
    f_ext = np.zeros_like(f_int)
    f_ext[2 * continuum.input_node: 2 * continuum.input_node + 2] = (
        result.load_factors[level] * design.load * np.asarray(scene.input_direction))
    out = np.zeros_like(f_int)
    out[layout.free] = (f_int - f_ext)[layout.free]
    return out.reshape(-1, 2), continuum


def test_closing_slit_faces_carry_equal_and_opposite_resultants():
    scene, design = cshape("on")
    result = analyze(scene, design)
    assert result.ok and not result.crosses_itself and result.self_contact[-1].pairs > 0
    r, continuum = _free_residual(scene, design, result, -1)
    upper = continuum.nodes[:, 1] > 4.5  # the slit's mid-height
    f_upper, f_lower = r[upper].sum(axis=0), r[~upper].sum(axis=0)
    magnitude = np.linalg.norm(f_upper)
    assert magnitude > 1.0, "the slit must be closed and pressed"
    assert np.linalg.norm(f_upper + f_lower) < 1e-6 * magnitude
    # the multipliers' total normal force is what equilibrium says the faces carry
    assert abs(result.self_contact[-1].normal_force - magnitude) < 0.01 * magnitude


def _pressed_strip(mu, ratio, load=1.0, spread=False):
    """A cantilever strip (12 x 1 mm) over a block (14 x 2 mm, bottom held) 0.1 mm below;
    the tip load presses it down and pulls it along x with F_t / F_n = ratio."""
    block = rect_block(14, 2, 14.0, 2.0, y0=-2.1)
    strip = rect_block(12, 1, 12.0, 1.0, x0=1.0)
    nodes, cells = join(block, strip)
    fixed = np.zeros((len(nodes), 2), dtype=bool)
    fixed[np.abs(nodes[:, 1] + 2.1) < 1e-9] = True
    strip_nodes = np.arange(len(block[0]), len(nodes))
    fixed[strip_nodes[np.abs(nodes[strip_nodes, 0] - 1.0) < 1e-9]] = True
    f_ext = np.zeros(2 * len(nodes))
    tip = strip_nodes[np.abs(nodes[strip_nodes, 0] - 13.0) < 1e-9]
    if spread:  # the load spread over the strip's top face instead
        tip = strip_nodes[np.abs(nodes[strip_nodes, 1] - 1.0) < 1e-9]
    f_ext[2 * tip] = ratio * load / len(tip)
    f_ext[2 * tip + 1] = -load / len(tip)
    system, factors, disps, status, reason, _ = run_custom(nodes, cells, fixed, f_ext, settings_scene(mu=mu))
    assert status is Status.CONVERGED, reason
    r = reactions(system, disps[-1].ravel()).reshape(-1, 2)
    below = np.arange(len(block[0]))
    return system, disps, r[below].sum(axis=0), len(block[0])


def test_stick_and_slip_between_two_deforming_members():
    """Slip: the contact force on the block (its support reactions) leans at mu; stick:
    less than mu and the contact points do not slide on each other."""
    system, _, force, _ = _pressed_strip(mu=0.1, ratio=1.0)
    assert system.self_contact.history[-1].stick == 2
    assert abs(abs(force[0] / force[1]) - 0.1) < 0.003
    system, disps, force, nb = _pressed_strip(mu=1.0, ratio=0.2)
    level = system.self_contact.history[-1]
    assert level.pairs > 0 and level.stick == 1
    assert abs(force[0] / force[1]) < 1.0
    # sticking: the strip's touching nodes move along x with the block's surface under them
    first = next(k for k, lv in enumerate(system.self_contact.history) if lv.pairs)
    touching = np.flatnonzero(system.self_contact.history[first].touching)
    strip_touching = touching[touching >= nb]
    du = disps[-1][strip_touching, 0] - disps[first][strip_touching, 0]
    x = system.reference
    below = np.array([np.argmin(np.where(np.arange(len(x)) < nb, np.abs(x[:, 0] - x[j, 0])
                                         + np.abs(x[:, 1] + 0.1), np.inf)) for j in strip_touching])
    du_below = disps[-1][below, 0] - disps[first][below, 0]
    assert np.abs(du - du_below).max() < 0.05 * max(np.abs(du).max(), 1e-3) + 2e-3



def _merged(nodes, cells, tol=1e-9):
    """Nodes closer than ``tol`` merged into one (the first), cells renumbered."""
    key = np.round(nodes / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return nodes[np.sort(first)], rank[inverse.ravel()][cells]


def _tributary(xs):
    """Half the distance to each neighbour along a straight row of nodes at ``xs`` (mm)."""
    order = np.argsort(xs)
    spacing = np.diff(xs[order])
    out = np.zeros(len(xs))
    out[order[:-1]] += 0.5 * spacing
    out[order[1:]] += 0.5 * spacing
    return out


def _slit_block(upper_cells, q=100.0, width=8.0, height=2.0, spine=2.0, gap=0.0011):
    """One block 8 x 4 mm on frictionless rollers, cut by a horizontal slit from its right
    end to x = ``spine`` (the slit 1.1 um wide, just above the touching-at-rest distance),
    under a uniform nominal pressure ``q`` (MPa) on top. The lower face of the slit has
    nodes 0.5 mm apart, the upper one ``(width - spine) / (2 upper_cells)``.

    Returns the slit faces' pressures (nominal, MPa) at their nodes right of the slit tip,
    the faces' node x, and the acting pairs at full load.
    """
    lower = rect_block(8, 4, width, height, y0=-height)
    upper_left = rect_block(2, 4, spine, height, y0=gap)
    upper_right = rect_block(upper_cells, 4, width - spine, height, x0=spine, y0=gap)
    nodes, cells = join(lower, upper_left, upper_right)
    nodes[(nodes[:, 0] <= spine + 1e-9) & (np.abs(nodes[:, 1] - gap) < 1e-12), 1] = 0.0  # the spine is solid
    nodes, cells = _merged(nodes, cells)
    fixed = np.zeros((len(nodes), 2), dtype=bool)
    bottom = np.abs(nodes[:, 1] + height) < 1e-9
    fixed[bottom, 1] = True
    fixed[bottom & (np.abs(nodes[:, 0]) < 1e-9), 0] = True
    scene = settings_scene(steps=4).with_changes(fidelity={"residual_tol": 1e-8})
    top = np.flatnonzero(np.abs(nodes[:, 1] - (height + gap)) < 1e-9)
    f_ext = np.zeros(2 * len(nodes))
    f_ext[2 * top + 1] = -q * _tributary(nodes[top, 0]) * scene.thickness
    system, _, disps, status, reason, _ = run_custom(nodes, cells, fixed, f_ext, scene)
    assert status is Status.CONVERGED, reason
    f_int = assemble(system.layout, disps[-1].ravel(), system.dNdX, system.weights, system.mu, system.lam,
                     True)[1].reshape(-1, 2)
    tip = np.flatnonzero((np.abs(nodes[:, 0] - spine) < 1e-9) & (np.abs(nodes[:, 1]) < 1e-12))
    out = {}
    for name, y, sign in (("lower", 0.0, 1.0), ("upper", gap, -1.0)):
        face = np.flatnonzero((np.abs(nodes[:, 1] - y) < 1e-12) & (nodes[:, 0] > spine + 1e-9))
        tributary = _tributary(nodes[np.concatenate([face, tip]), 0])[:len(face)]
        # f_int at a slit-face node is the contact force it receives (nothing else acts there)
        out[name] = (-sign * f_int[face, 1] / (tributary * scene.thickness), nodes[face, 0], tributary,
                     f_int[face, 0] / (tributary * scene.thickness))
    return out, system.self_contact.history[-1]


@pytest.mark.parametrize("upper_cells, pointwise", [(6, 0.01), (4, 0.05)])
def test_patch_test_a_slit_block_transmits_a_uniform_pressure(upper_cells, pointwise):
    """Contact patch test: a block cut by a slit, pressed uniformly, deforms homogeneously
    only if the closed slit carries the applied pressure q uniformly (frictionless, so no
    shear). Checked at the nodes two cell radii or more from the slit tip (the tip is a
    wedge whose first edges are neighbours, never pairs). Matching faces (both 0.5 mm):
    within 1 % at every node (a penetration within delta = 1 um changes a column's 4 %
    strain by at most 0.6 %). Non-matching faces (0.5 and 0.75 mm): node-to-segment
    contact passes the patch test only approximately there (each node's share of the
    pressure depends on where it projects): within 5 % pointwise and 0.5 % in the
    resultant."""
    q = 100.0
    faces, level = _slit_block(upper_cells, q)
    assert level.pairs > 0 and level.max_penetration <= 1e-3
    for name, (pressure, x, tributary, shear) in faces.items():
        away = x > 2.0 + 1.9  # two cell radii or more from the tip
        np.testing.assert_allclose(pressure[away], q, rtol=pointwise, err_msg=f"{name} face")
        resultant = np.sum(pressure[away] * tributary[away]) / np.sum(tributary[away])
        assert abs(resultant - q) < 0.005 * q, name
        assert np.abs(shear[away]).max() < 0.02 * q, name


def _arm_gap(nodes, cells, displacement):
    """Vertical gap (mm) between the C's arms right of the spine, negative once they
    overlap: the least height of a node of one arm above (below, for the lower arm's
    nodes) the facing boundary of the other arm. Written out here from the deformed
    boundary."""
    from solver.contact.discs import boundary_edges

    x = nodes + displacement
    arms = nodes[:, 0] > 8.0
    upper, lower = arms & (nodes[:, 1] > 4.5), arms & (nodes[:, 1] < 4.5)
    edges = boundary_edges(cells)

    def heights(points, arm, pick):
        """The arm's boundary height at each point's x: its top (pick=max) or bottom (min)."""
        own = edges[arm[edges[:, 0]] & arm[edges[:, 1]]]
        a, b = x[own[:, 0]], x[own[:, 1]]
        out = np.full(len(points), np.nan)
        for i, px in enumerate(points[:, 0]):
            over = (np.minimum(a[:, 0], b[:, 0]) <= px) & (px <= np.maximum(a[:, 0], b[:, 0]))
            if over.any():
                span = np.where(b[over, 0] != a[over, 0], b[over, 0] - a[over, 0], 1.0)
                out[i] = pick(a[over, 1] + (px - a[over, 0]) / span * (b[over, 1] - a[over, 1]))
        return out

    above = x[upper, 1] - heights(x[upper], lower, np.max)
    below = heights(x[lower], upper, np.min) - x[lower, 1]
    return float(np.nanmin(np.concatenate([above, below])))


def test_the_first_self_contact_is_located_inside_the_increment():
    """The load at which the C's arms first touch is bracketed by two converged levels at
    most onset_tol / n apart, around the load at which they meet on the path without
    self-contact (gap between the arms interpolated over fine levels, computed here)."""
    scene, design = cshape("off", steps=40)
    free = analyze(scene, design)
    assert free.ok
    gaps = np.array([_arm_gap(free.nodes, free.cells, d) for d in free.displacements])
    k = int(np.argmax(gaps <= 0.0))
    assert k > 0 and gaps[k - 1] > 0.0
    lf = free.load_factors
    meet = lf[k - 1] + gaps[k - 1] / (gaps[k - 1] - gaps[k]) * (lf[k] - lf[k - 1])
    for steps in (5, 10):
        scene, design = cshape("on", steps=steps)
        result = analyze(scene, design)
        assert result.ok
        first = next(i for i, level in enumerate(result.self_contact) if level.pairs)
        below, touched = result.load_factors[first - 1], result.load_factors[first]
        assert touched - below <= scene.contact.onset_tol / steps * (1 + 1e-9)
        # the linear interpolation over 1/40 steps is good to well below one onset step
        assert below - 0.002 <= meet <= touched + 0.002, (below, meet, touched)


def test_a_sliding_node_keeps_its_stick_anchor_on_the_next_master_edge():
    """A node sliding past the end of its master edge onto the next (collinear) edge keeps
    its tangential multiplier and its anchor: the trial traction of the new pair
    continues the old pair's (without the hand-over it would restart from zero)."""
    nodes, cells = join(rect_block(6, 1, 6.0, 1.0), rect_block(5, 1, 6.0, 1.0, x0=0.3, y0=1.05))
    fixed = np.zeros((len(nodes), 2), dtype=bool)
    fixed[:3] = True
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells, fixed, 0, 0, 0.0)
    term = sc.self_contact_term(settings_scene(mu=0.3), continuum)
    term.bind(dof_layout(cells, fixed))
    upper = nodes[:, 1] > 1.02

    def moved(dx):  # the upper strip 10 um into the lower one, slid by dx along x
        u = np.zeros_like(nodes)
        u[upper] = [dx, -0.06]
        return u.ravel()

    state = term.initial_state()
    for dx in (0.0, 0.05):  # touch (anchors), then an elastic slip (a tangential multiplier)
        state = term.search(state, moved(dx))
        term.prepare(state)
        term.augment(moved(dx), state, 1e-6)
    before = state.copy()
    u3 = moved(0.2)  # the upper face's nodes pass the lower face's vertices (0.5 mm apart)
    state = term.search(state, u3)
    term.prepare(state)
    term.augment(u3, state, 1e-6)
    ne, edges = term.ne, term.boundary.edges
    x = nodes + u3.reshape(-1, 2)
    eps_t = term.eps_t_factor * term.penalty

    def trial(s, m, xi0, lam_t):
        z = np.concatenate([x[s], x[edges[m, 0]], x[edges[m, 1]]])[None]
        return lam_t + eps_t * sc._gap_derivatives_numpy(z, False, np.array([xi0]), hessian=False)[0][0]

    handed = 0
    for q in np.flatnonzero(state.anchored & ~np.isin(state.keys, before.keys[before.anchored])):
        s, m = divmod(int(state.keys[q]), ne)
        olds = [p for p in np.flatnonzero(before.anchored) if before.keys[p] // ne == s]
        old = [p for p in olds if edges[before.keys[p] % ne, 1] == edges[m, 0]
               or edges[before.keys[p] % ne, 0] == edges[m, 1]]
        if not old or state.anchored[np.searchsorted(state.keys, before.keys[old[0]])]:
            continue
        p = old[0]
        expected = trial(s, before.keys[p] % ne, before.xi0[p], before.lam_t[p])
        assert abs(expected) > 1.0, "the old pair carried a tangential traction"
        assert trial(s, m, state.xi0[q], state.lam_t[q]) == pytest.approx(expected, rel=1e-9)
        handed += 1
    assert handed >= 2


def e_shape(steps, load=120.0):
    """An E clamped at the left (three arms two cells thick): a downward load at the upper
    arm's tip closes the upper slit first and then, pushing the middle arm down, the lower."""
    scene = Scene.from_mapping({
        "domain": {"cells_x": 16, "cells_y": 11, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.1, 30.0], "fix": "xy"}],
        "input": {"point": [26.0, 15.25], "direction": [0.0, -1.0]},
        "output": {"point": [26.0, 15.25]},
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": True, "self_contact": "on"},
        "fidelity": {"load_steps": steps},
    })
    row, col = cell_index(scene.mesh)
    keep = (row <= 1) | ((row >= 4) & (row <= 5)) | (row >= 9) | (col <= 3)
    lower_arm = np.unique(scene.mesh.cells[(row <= 1) & (col > 3)])
    return scene, sculpted(scene, keep, load), scene.mesh.nodes[lower_arm, 1].max()


def test_a_second_self_contact_is_located_inside_the_increment():
    """The lower slit closes while the upper one is already closed: that second contact is
    bracketed by two levels at most onset_tol / n apart, around the load at which it starts
    at 40 times finer steps (to one fine step)."""
    def second_onset(result, lower_top):
        lower = result.nodes[:, 1] <= lower_top + 1e-9
        k = next(i for i, level in enumerate(result.self_contact) if np.any(level.touching & lower))
        assert any(level.pairs for level in result.self_contact[:k])  # the upper slit touched first
        return result.load_factors[k - 1], result.load_factors[k]

    scene, design, lower_top = e_shape(5)
    coarse = analyze(scene, design)
    fine_scene, _, _ = e_shape(200)
    fine = analyze(fine_scene, design)
    assert coarse.ok and fine.ok
    below, touched = second_onset(coarse, lower_top)
    assert touched - below <= scene.contact.onset_tol / 5 * (1 + 1e-9)
    _, fine_touched = second_onset(fine, lower_top)
    assert below - 1.0 / 200 <= fine_touched <= touched + 1.0 / 200, (below, touched, fine_touched)
