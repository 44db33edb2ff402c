"""Verification of the finite-element core: patch tests, tangents, kernels, statuses."""

import numpy as np
import pytest


from solver import Design, Scene, Status, analyze
from solver.geometry.continuum import build_continuum
from solver.geometry.elements import build_element_geometry
from solver.mechanics import _kernels
from solver.mechanics.assembly import assemble, dof_layout, element_forces
from solver.mechanics.material import lame

from helpers import CountingClock, cantilever_scene, grid_masks

MU, LAM = lame(2100.0, 0.3)


@pytest.fixture(scope="module")
def concave_mesh(paper_scene):
    """A smoothed honeycomb with holes: many concave cells."""
    scene = paper_scene.with_changes(smoothing={"remove_unaffected_cells": False})
    masks = grid_masks(5, 4, (0, 0, 43.3, 38), 2.2)
    continuum, reason = build_continuum(scene, masks)
    assert continuum is not None, reason
    return continuum


def _concave_fraction(nodes, cells):
    p = nodes[cells]
    a, b, c = p, np.roll(p, -1, axis=1), np.roll(p, -2, axis=1)
    turn = (b[..., 0] - a[..., 0]) * (c[..., 1] - b[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - b[..., 0])
    return np.mean(np.any(turn < -1e-9, axis=1))


def _boundary_nodes(cells):
    sides = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    unique, counts = np.unique(sides, axis=0, return_counts=True)
    return np.unique(unique[counts == 1])


def _patch_residual(mesh, F0, points, correction):
    geometry = build_element_geometry(mesh.nodes, mesh.cells, points, correction)
    fixed = np.zeros((len(mesh.nodes), 2), dtype=bool)
    fixed[_boundary_nodes(mesh.cells)] = True
    layout = dof_layout(mesh.cells, fixed)
    u = ((mesh.nodes @ (F0 - np.eye(2)).T) + [0.3, -0.2]).ravel()
    _, f_int, _, bad = assemble(layout, u, geometry.dNdX, geometry.weights, MU, LAM, True)
    assert len(bad) == 0
    scale = np.abs(f_int).max()
    return np.abs(f_int[layout.free]).max() / scale


def test_mesh_has_concave_cells(concave_mesh):
    assert _concave_fraction(concave_mesh.nodes, concave_mesh.cells) > 0.05


@pytest.mark.parametrize("F0", [np.array([[1.3, 0.2], [-0.1, 0.8]]), np.array([[1.0, 0.05], [0.0, 1.0]])])
def test_homogeneous_deformation_patch_test_with_correction(concave_mesh, F0):
    # The affine field satisfies the discrete equations at every interior node.
    assert _patch_residual(concave_mesh, F0, 3, True) < 1e-10


def test_patch_test_fails_without_correction(concave_mesh):
    # Guards the test itself: plain MVC quadrature is inconsistent on concave cells.
    assert _patch_residual(concave_mesh, np.array([[1.3, 0.2], [-0.1, 0.8]]), 3, False) > 1e-6


def test_linear_displacement_patch_test_solved(concave_mesh):
    """Solve for the interior nodes with the boundary prescribed: affine to 1e-10."""
    mesh = concave_mesh
    geometry = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    fixed = np.zeros((len(mesh.nodes), 2), dtype=bool)
    fixed[_boundary_nodes(mesh.cells)] = True
    layout = dof_layout(mesh.cells, fixed)
    F0 = np.array([[1.02, 0.01], [0.015, 0.99]])
    exact = ((mesh.nodes @ (F0 - np.eye(2)).T) + [0.1, 0.2]).ravel()
    u = exact.copy()
    u[layout.free] = 0.0  # start the interior from rest
    for _ in range(10):
        _, f_int, data, _ = assemble(layout, u, geometry.dNdX, geometry.weights, MU, LAM, True)
        from scipy.sparse.linalg import spsolve

        u[layout.free] -= spsolve(layout.matrix(data).tocsc(), f_int[layout.free])
    assert np.abs(u - exact).max() / np.abs(exact).max() < 1e-10


def test_rigid_rotation_by_90_degrees_gives_zero_stress(concave_mesh):
    mesh = concave_mesh
    geometry = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    layout = dof_layout(mesh.cells, np.zeros((len(mesh.nodes), 2), dtype=bool))
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    u = (mesh.nodes @ (R - np.eye(2)).T + [5.0, -3.0]).ravel()
    energy, f_int, _, bad = assemble(layout, u, geometry.dNdX, geometry.weights, MU, LAM, True)
    assert len(bad) == 0
    assert abs(energy) < 1e-9 * MU * geometry.weights.sum()
    assert np.abs(f_int).max() < 1e-9 * MU * np.sqrt(geometry.weights.sum())


@pytest.mark.parametrize("nonlinear", [True, False])
def test_tangent_matches_finite_differences(concave_mesh, nonlinear):
    mesh = concave_mesh
    geometry = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    fixed = np.zeros((len(mesh.nodes), 2), dtype=bool)
    fixed[:3] = True
    layout = dof_layout(mesh.cells, fixed)
    rng = np.random.default_rng(0)
    u = 0.05 * rng.standard_normal(layout.ndof)
    _, f0, data, _ = assemble(layout, u, geometry.dNdX, geometry.weights, MU, LAM, nonlinear)
    K = layout.matrix(data)
    direction = np.zeros(layout.ndof)
    direction[layout.free] = rng.standard_normal(layout.nfree)
    h = 1e-6
    fp = assemble(layout, u + h * direction, geometry.dNdX, geometry.weights, MU, LAM, nonlinear)[1]
    fm = assemble(layout, u - h * direction, geometry.dNdX, geometry.weights, MU, LAM, nonlinear)[1]
    fd = ((fp - fm) / (2 * h))[layout.free]
    Kd = K @ direction[layout.free]
    assert np.linalg.norm(fd - Kd) / np.linalg.norm(Kd) < 1e-7


def test_residual_is_the_gradient_of_the_energy(concave_mesh):
    mesh = concave_mesh
    geometry = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    layout = dof_layout(mesh.cells, np.zeros((len(mesh.nodes), 2), dtype=bool))
    rng = np.random.default_rng(1)
    u = 0.05 * rng.standard_normal(layout.ndof)
    d = rng.standard_normal(layout.ndof)
    e = lambda v: assemble(layout, v, geometry.dNdX, geometry.weights, MU, LAM, True)[0]
    f = assemble(layout, u, geometry.dNdX, geometry.weights, MU, LAM, True)[1]
    h = 1e-6
    assert abs((e(u + h * d) - e(u - h * d)) / (2 * h) - f @ d) < 1e-6 * abs(f @ d)


@pytest.mark.parametrize("nonlinear", [True, False])
def test_numba_kernel_matches_numpy_twin(concave_mesh, nonlinear):
    mesh = concave_mesh
    g = build_element_geometry(mesh.nodes, mesh.cells, 7, True)
    rng = np.random.default_rng(2)
    u_e = 0.03 * rng.standard_normal((len(mesh.cells), 12))
    fast = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, nonlinear)
    slow = element_forces(u_e, g.dNdX, g.weights, MU, LAM, nonlinear)
    for a, b in zip(fast[:3], slow[:3]):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * np.abs(b).max())
    assert np.array_equal(fast[3], slow[3])


@pytest.mark.parametrize("nonlinear", [True, False])
def test_residual_only_kernel_matches_twin_and_full_call(concave_mesh, nonlinear):
    # Newton's line search evaluates without the tangent; its residual must be the same
    # numbers as the full evaluation's (a converged state is reached by either route).
    mesh = concave_mesh
    g = build_element_geometry(mesh.nodes, mesh.cells, 7, True)
    u_e = 0.03 * np.random.default_rng(3).standard_normal((len(mesh.cells), 12))
    energy, r, k, bad = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, nonlinear, False)
    full = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, nonlinear, True)
    slow = element_forces(u_e, g.dNdX, g.weights, MU, LAM, nonlinear, False)
    assert k.shape == (len(mesh.cells), 0)
    assert np.array_equal(energy, full[0]) and np.array_equal(r, full[1]) and np.array_equal(bad, full[3])
    np.testing.assert_allclose(r, slow[1], rtol=1e-11, atol=1e-11 * np.abs(slow[1]).max())
    np.testing.assert_allclose(energy, slow[0], rtol=1e-11)


def test_kernel_flags_inverted_cells_without_raising(concave_mesh):
    mesh = concave_mesh
    g = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    u_e = np.zeros((len(mesh.cells), 12))
    X = mesh.nodes[mesh.cells[5]]
    u_e[5] = np.column_stack([-2.0 * X[:, 0], np.zeros(6)]).ravel()  # mirror x -> -x: J = -1
    _, _, _, bad = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, True)
    assert bad[5] and bad.sum() == 1


def test_kernel_asked_to_stop_at_a_bad_cell_stops_there_and_changes_nothing_else(concave_mesh):
    mesh = concave_mesh
    g = build_element_geometry(mesh.nodes, mesh.cells, 3, True)
    u_e = 0.01 * np.random.default_rng(3).standard_normal((len(mesh.cells), 12))
    for with_tangent in (False, True):  # an admissible state: bitwise the same outputs
        full = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, True, with_tangent)
        stopping = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, True, with_tangent, stop_at_bad=True)
        for a, b in zip(full, stopping):
            np.testing.assert_array_equal(a, b)
    for cell in (5, 7):
        X = mesh.nodes[mesh.cells[cell]]
        u_e[cell] = np.column_stack([-2.0 * X[:, 0], np.zeros(6)]).ravel()  # mirror x -> -x: J = -1
    _, _, _, bad = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, True, False)
    assert np.flatnonzero(bad).tolist() == [5, 7]
    _, _, _, bad = _kernels.element_forces(u_e, g.dNdX, g.weights, MU, LAM, True, False, stop_at_bad=True)
    assert np.flatnonzero(bad).tolist() == [5]


# --- statuses on deliberately bad cases ---------------------------------------------


def test_excessive_load_returns_a_status():
    scene, _, _ = cantilever_scene(30, 4, 1.0, load_steps=10)
    result = analyze(scene, Design(np.zeros((0, 5)), 1.0e8), deadline=1e9)  # counted work decides
    # The strip may fold onto itself on the way (self-contact is "auto"): a contact failure.
    assert result.status in (Status.NOT_CONVERGED, Status.INVERTED_ELEMENT, Status.SINGULAR_SYSTEM,
                             Status.CONTACT_NOT_CONVERGED, Status.CONTACT_CHATTERING)
    assert result.reason
    assert np.all(np.isfinite(result.path)) and result.load_reached < 1.0


def test_empty_design_is_infeasible(small_scene):
    result = analyze(small_scene, Design([[8.0, 6.0, 100.0, 0, 0]], 10.0))
    assert result.status is Status.INFEASIBLE and "no material" in result.reason
    assert result.timings["assembly"] == 0.0  # decided before any FE work


def test_ports_cut_off_is_infeasible(small_scene):
    out = small_scene.mesh.nodes[small_scene.output_node]
    result = analyze(small_scene, Design([[out[0], out[1], 2.5, 0, 0]], 10.0))
    assert result.status is Status.INFEASIBLE and "output port" in result.reason


@pytest.mark.parametrize("iterations", [0, 10])
def test_deadline_stops_after_the_work_it_allows(small_scene, monkeypatch, iterations):
    design = Design(np.zeros((0, 5)), 500.0)  # 27 Newton iterations over 10 levels without a deadline
    CountingClock.install(monkeypatch)
    result = analyze(small_scene, design, deadline=iterations + 0.5)
    assert result.status is Status.TIMEOUT and "deadline" in result.reason
    assert result.newton_iterations == iterations
    assert np.all(np.isfinite(result.path)) and len(result.path) == len(result.load_factors)
    assert (result.load_reached > 0.0) is (iterations > 0) and result.load_reached < 1.0
    unlimited = analyze(small_scene, design, deadline=1e9)
    np.testing.assert_array_equal(result.path, unlimited.path[: len(result.path)])


def test_converged_result_is_complete_and_finite(small_scene):
    result = analyze(small_scene, Design(np.zeros((0, 5)), 50.0))
    assert result.status is Status.CONVERGED and result.reason == ""
    n = small_scene.fidelity.load_steps
    assert result.path.shape == (n + 1, 2) and np.all(np.isfinite(result.path))
    np.testing.assert_allclose(result.load_factors, np.linspace(0, 1, n + 1))
    assert result.displacements.shape == (n + 1, len(result.nodes), 2)
    assert np.all(result.displacements[0] == 0)
    assert 0 < result.volume_fraction < 1
    assert set(result.timings) >= {"mesh", "shape_functions", "assembly", "linear_solve", "total"}


def test_small_strain_mode_runs_one_linear_solve():
    scene, _, _ = cantilever_scene(30, 4, 1.0, load_steps=10)
    linear = scene.with_changes(effects={"geometric_nonlinearity": False})
    result = analyze(linear, Design(np.zeros((0, 5)), 0.5))
    assert result.status is Status.CONVERGED and result.effects["geometric_nonlinearity"] is False
    assert result.newton_iterations == 1
    # linear theory: the path is a straight line scaled by the load factor
    steps = np.diff(result.path, axis=0)
    np.testing.assert_allclose(steps, np.broadcast_to(steps[0], steps.shape), rtol=1e-10, atol=1e-14)
    nonlinear = analyze(scene, Design(np.zeros((0, 5)), 0.5))
    # at a small load the two agree to first order
    np.testing.assert_allclose(result.path[-1], nonlinear.path[-1], atol=2e-3 * np.ptp(nonlinear.path) + 1e-9)


# --- counted work budgets (scene.limits) --------------------------------------------


def test_newton_budget_stops_the_analysis_by_counted_work(small_scene):
    design = Design(np.zeros((0, 5)), 50.0)
    free = analyze(small_scene.with_changes(limits={"newton_budget_per_step": 0}), design)
    assert free.status is Status.CONVERGED
    from solver.stepping.loop import BUDGET_MIN_STEPS

    n = max(small_scene.fidelity.load_steps, BUDGET_MIN_STEPS)
    per_step = max(1, free.newton_iterations // (2 * n))  # half of what the design needs
    tight = analyze(small_scene.with_changes(limits={"newton_budget_per_step": per_step}), design)
    assert tight.status is Status.NOT_CONVERGED and "work budget" in tight.reason
    # The budget is checked before every Newton solve, so it overruns by at most one solve.
    assert tight.newton_iterations <= per_step * n + small_scene.fidelity.max_newton_iterations
    assert tight.newton_iterations < free.newton_iterations


def test_failed_increment_budget_counts_every_failed_solve(small_scene):
    # One Newton iteration per increment cannot meet the tolerance: every solve fails.
    scene = small_scene.with_changes(fidelity={"max_newton_iterations": 1},
                                     limits={"max_failed_increments": 3, "max_cutbacks": 40})
    result = analyze(scene, Design(np.zeros((0, 5)), 50.0))
    assert result.status is Status.NOT_CONVERGED and "3 failed increments" in result.reason
    assert result.newton_iterations == 3 and result.work["failed_increments"] == 3
    unlimited = analyze(scene.with_changes(limits={"max_failed_increments": 0}), Design(np.zeros((0, 5)), 50.0))
    assert unlimited.newton_iterations > 3  # without the budget the cut-back cap decides


# --- failing fast: the Newton stall test and failures without load progress ---------


def test_a_stalled_newton_solve_ends_after_its_window_of_iterations():
    # 1e8 N on a slender strip: Newton never brings the residual of the first
    # increment below its first iterate: the test fires after that one and a window of k more.
    scene, _, _ = cantilever_scene(30, 4, 1.0, load_steps=10)
    design = Design(np.zeros((0, 5)), 1.0e8)
    for window in (4, 10):
        limited = scene.with_changes(fidelity={"max_newton_iterations": 200},
                                     limits={"newton_stall": window, "max_failed_increments": 1})
        result = analyze(limited, design, deadline=1e9)
        assert result.status is Status.NOT_CONVERGED and result.newton_iterations == window + 1
        assert f"Newton stalled: {window} iterations" in result.reason and result.load_reached == 0.0
    unlimited = analyze(limited.with_changes(limits={"newton_stall": 0}), design, deadline=1e9)
    assert unlimited.newton_iterations > 10 and "stalled" not in unlimited.reason


def test_a_slowly_but_surely_converging_design_is_not_cut_back():
    # The strip at 3 kN needs about 15 Newton iterations an increment with a residual
    # that rises for several iterations before it falls: the stall test must not fire.
    scene, _, _ = cantilever_scene(30, 4, 1.0, load_steps=10)
    design = Design(np.zeros((0, 5)), 3000.0)
    default = analyze(scene, design, deadline=1e9)
    off = analyze(scene.with_changes(limits={"newton_stall": 0, "max_stalled_failures": 0}), design, deadline=1e9)
    assert off.status is Status.CONVERGED and off.newton_iterations > 10 * scene.fidelity.load_steps
    assert default.status is Status.CONVERGED and default.work["failed_increments"] == 0
    assert default.newton_iterations == off.newton_iterations and np.array_equal(default.path, off.path)


def test_failures_without_load_progress_end_the_analysis(small_scene):
    # Two voids and 6 kN: the boundary crosses itself near half the load; every retry
    # fails there again while the level creeps on by tiny accepted steps.
    design = Design([[5.0, 5.0, 2.0, 0, 0], [12.0, 5.0, 2.0, 0, 0]], 6000.0)
    stalled = analyze(small_scene, design, deadline=1e9)
    budget = small_scene.limits.max_stalled_failures
    assert stalled.status is not Status.CONVERGED
    assert f"{budget} increments failed while the load advanced by less than" in stalled.reason
    free = analyze(small_scene.with_changes(limits={"max_stalled_failures": 0}), design, deadline=1e9)
    assert free.status is stalled.status and "16 failed increments, the budget" in free.reason
    assert stalled.work["failed_increments"] < free.work["failed_increments"]
    assert free.load_reached - stalled.load_reached < small_scene.limits.stall_progress / small_scene.fidelity.load_steps


def test_a_run_of_halvings_of_one_increment_counts_once_against_progress(small_scene):
    # One Newton iteration cannot meet a round-off tolerance: the first increment is
    # halved until max_cutbacks ends it, one run that the progress budget counts once.
    scene = small_scene.with_changes(fidelity={"max_newton_iterations": 1, "residual_tol": 1e-14},
                                     limits={"max_failed_increments": 0, "max_stalled_failures": 2})
    result = analyze(scene, Design(np.zeros((0, 5)), 500.0), deadline=1e9)
    assert result.status is Status.NOT_CONVERGED and result.load_reached == 0.0
    assert result.work["failed_increments"] == scene.limits.max_cutbacks + 1
    assert "increments failed while the load" not in result.reason
