"""Hard cases: loads and load stepping (reversal, extreme loads, a limit point, step counts)."""


import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from solver import Design, Scene, Status, analyze

from hardcase import cell_index, run_case, sculpted
from helpers import CountingClock, cantilever_scene, config_path


@pytest.fixture(scope="module")
def exact():
    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml"))
    return scene.with_changes(smoothing={"remove_unaffected_cells": False})


def frame(scene):
    """The I-shaped frame of test_hard_geometry: mirror-symmetric about the ports' axis."""
    row, col = cell_index(scene.mesh)
    return (row <= 1) | (row >= 23) | ((col >= 22) & (col <= 26))


def mirrored_error(plus, minus):
    """Largest deviation from path(-F) = mirror(path(F)) over the path length (-)."""
    u, v = plus.path - plus.path[0], minus.path - minus.path[0]
    v = v * np.array([-1.0, 1.0])
    return np.max(np.linalg.norm(u - v, axis=1)) / np.sum(np.linalg.norm(np.diff(u, axis=0), axis=1))


def test_load_reversal_mirrors_the_path(exact):
    """The scene and the frame are mirror-symmetric, so path(-F) is the mirror image
    of path(F): u_x odd and u_y even in F, at every level (a nonlinear statement:
    the output's vertical motion is a purely geometric effect)."""
    design = sculpted(exact, frame(exact), 1000.0)
    plus = run_case(exact, design, {Status.CONVERGED})
    minus = run_case(exact, Design(design.masks, -1000.0), {Status.CONVERGED})
    u = plus.path[-1] - plus.path[0]
    assert u[1] > 0.5 * abs(u[0])  # the vertical motion is no small effect here
    # Unsmoothed cells are mirror images of each other: exact to the Newton tolerance.
    raw = exact.with_changes(smoothing={"passes": 0})
    assert mirrored_error(run_case(raw, design, {Status.CONVERGED}),
                          run_case(raw, Design(design.masks, -1000.0), {Status.CONVERGED})) < 1e-8
    # Smoothed cells: the sub-triangulation of a poorly shaped cell is not mirror-
    # equivariant, so the symmetry holds to the quadrature error (docs/accuracy.md).
    assert mirrored_error(plus, minus) < 5e-3
    q25 = exact.with_changes(fidelity={"quadrature": 25})
    assert mirrored_error(run_case(q25, design, {Status.CONVERGED}),
                          run_case(q25, Design(design.masks, -1000.0), {Status.CONVERGED})) < 5e-4


def _inclined_elastica(alpha, phi):
    """Tip angle and tip position / L of an inextensible cantilever under a dead tip
    load at angle ``phi`` from its axis, alpha = P L^2 / EI (shooting on theta'(0))."""

    def rhs(_, z):
        theta, kappa = z[0], z[1]
        return [kappa, -alpha * np.sin(phi - theta), np.cos(theta), np.sin(theta)]

    def end(kappa0):
        return solve_ivp(rhs, (0.0, 1.0), [0.0, kappa0, 0.0, 0.0], rtol=1e-11, atol=1e-12).y[:, -1]

    # theta'(1) = 0: the first root in kappa0 is the stable branch of a moderate load.
    grid = np.linspace(1e-6, 2.0 * alpha, 200)
    values = [end(k)[1] for k in grid]
    lo = next(i for i in range(len(grid) - 1) if values[i] * values[i + 1] < 0)
    theta, _, x, y = end(brentq(lambda k: end(k)[1], grid[lo], grid[lo + 1], xtol=1e-13))
    return theta, x, y


def _strip(direction, load_steps):
    scene, L, h = cantilever_scene(60, 6, 1.0, load_steps=load_steps)
    return scene.with_changes(input_direction=tuple(direction)), L, h


def _end_angle(result, scene):
    """Centre-line direction (deg) at the tip: chord from the mid-height node two cells
    before the tip to the tip node, deformed."""
    x = result.nodes + result.displacements[-1]
    tip = np.argmin(np.linalg.norm(result.nodes - scene.mesh.nodes[scene.input_node], axis=1))
    back = np.argmin(np.linalg.norm(result.nodes - (result.nodes[tip] - [2.0 * np.sqrt(3.0), 0.0]), axis=1))
    d = x[tip] - x[back]
    return float(np.degrees(np.arctan2(d[1], d[0])))


def test_slender_strip_rotates_past_90_degrees_as_the_elastica(exact):
    """A dead tip load at 135 deg with PL^2/EI = 5 turns the tip by 101 deg."""
    phi = np.radians(135.0)
    scene, L, h = _strip((np.cos(phi), np.sin(phi)), 40)
    EI = scene.E / (1.0 - scene.nu**2) * scene.thickness * h**3 / 12.0
    alpha = 5.0
    result = run_case(scene, Design(np.zeros((0, 5)), alpha * EI / L**2), {Status.CONVERGED})
    theta, x, y = _inclined_elastica(alpha, phi)
    assert np.degrees(theta) > 100.0
    tip = result.path[-1] - result.path[0]
    expected = np.array([(x - 1.0) * L, y * L])  # displacement of the tip
    assert np.linalg.norm(tip - expected) / L < 0.03
    assert abs(_end_angle(result, scene) - np.degrees(theta)) < 4.0


@pytest.mark.parametrize("load", [2000.0, -2000.0])
def test_extreme_load_on_a_slender_strip(load):
    """+-2000 N on the strip is PL^2/EI ~ 30: far beyond the elastica's small-strain
    premise; the solver converges or says why, and a dead load never turns the tip
    past its own direction (135 deg for +2000 N, -45 deg for -2000 N)."""
    phi = np.radians(135.0)
    scene, _, _ = _strip((np.cos(phi), np.sin(phi)), 20)
    result = run_case(scene, Design(np.zeros((0, 5)), load),
                      {Status.CONVERGED, Status.NOT_CONVERGED, Status.INVERTED_ELEMENT})
    if result.status is Status.CONVERGED:
        angle = _end_angle(result, scene)
        if load > 0:
            assert 90.0 < angle < 140.0
        else:
            assert -50.0 < angle < 0.0


def _arch():
    """A clamped shallow arch (parabolic centre line, rise 4 mm over 69 mm, about 2
    cells thick) loaded down at its apex."""
    nx, ny = 40, 8
    width, height = nx * np.sqrt(3.0), 1.5 * ny
    apex = [width / 2.0, 1.5 + 4.0 + 1.1]
    scene = Scene.from_mapping({
        "name": "arch", "domain": {"cells_x": nx, "cells_y": ny, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 2.0, height + 1.0]}, {"box": [width - 2.0, -1.0, width + 0.1, height + 1.0]}],
        "input": {"point": apex, "direction": [0.0, -1.0]},
        "output": {"point": apex},
        "smoothing": {"remove_unaffected_cells": False},
        "effects": {"contact": "off"},
        "fidelity": {"load_steps": 40},
    })
    c = scene.mesh.centroids
    centre_line = 1.5 + 4.0 * (1.0 - ((c[:, 0] - width / 2.0) / (width / 2.0)) ** 2)
    return scene, np.abs(c[:, 1] - centre_line) < 1.1


def test_limit_point_snap_through_of_a_shallow_arch():
    """Under load control the apex follows the stable branch to the limit load and
    then snaps to the far (inverted) branch. The snap load is a property of the arch:
    the same whatever load is requested, to the increment size.

    No independent value of this arch's limit load is at hand (it is about 16 N here),
    so the test asserts only what holds for any limit point: a jump, softening before
    it, the same snap load for every requested load, and no snap in a linear analysis."""
    scene, keep = _arch()
    snaps, steps = [], []
    for requested in (20.0, 30.0, 50.0):
        result = run_case(scene, sculpted(scene, keep, requested), {Status.CONVERGED})
        uy = result.path[:, 1] - result.path[0, 1]
        p = result.load_factors * requested
        jumps = np.abs(np.diff(uy))
        k = int(np.argmax(jumps))
        assert jumps[k] > 5.0 * np.median(jumps)  # a snap, not a smooth path
        snaps.append(p[k + 1])
        steps.append(requested / scene.fidelity.load_steps)
        # Approaching the limit the structure softens: the secant stiffness just
        # before the snap is well below the initial one.
        initial = uy[1] / p[1]
        before = (uy[k] - uy[k - 1]) / (p[k] - p[k - 1])
        assert before / initial > 2.5
    assert min(snaps) < 20.0  # below the smallest requested load: a limit point, not the end of the path
    assert max(snaps) - min(snaps) <= max(steps) + 1e-9
    # Small-strain linear analysis has no limit point: smooth, proportional.
    linear = run_case(scene.with_changes(effects={"geometric_nonlinearity": False}), sculpted(scene, keep, 50.0),
                      {Status.CONVERGED})
    uy = linear.path[:, 1] - linear.path[0, 1]
    assert np.allclose(np.diff(uy), uy[1], rtol=1e-9)


def test_very_coarse_load_steps_reach_the_same_equilibrium(exact):
    """One nominal step of 1000 N (the solver cuts it back as it needs): the end state
    of a hyperelastic analysis without contact does not depend on the path taken."""
    design = sculpted(exact, frame(exact), 1000.0)
    tight = exact.with_changes(fidelity={"residual_tol": 1e-10})  # compare equilibria, not tolerances
    fine = run_case(tight, design, {Status.CONVERGED})
    coarse = run_case(tight.with_changes(fidelity={"load_steps": 1}), design, {Status.CONVERGED})
    assert len(coarse.path) >= 2 and coarse.load_factors[-1] == 1.0
    u_fine, u_coarse = fine.path[-1] - fine.path[0], coarse.path[-1] - coarse.path[0]
    assert np.linalg.norm(u_coarse - u_fine) < 1e-6 * np.linalg.norm(u_fine)


def test_very_fine_load_steps_with_room_for_them(exact):
    design = sculpted(exact, frame(exact), 1000.0)
    # Plain nominal steps (no turn refinement), so that every 50th fine level is a level of the 20.
    exact = exact.with_changes(fidelity={"load_steps": 20, "residual_tol": 1e-10, "turn_tol": 0.0})
    fine = exact.with_changes(fidelity={"load_steps": 1000}, limits={"max_increments": 2000})
    result = run_case(fine, design, {Status.CONVERGED})
    assert len(result.path) == 1001
    reference = run_case(exact, design, {Status.CONVERGED})
    assert np.allclose(result.path[::50], reference.path, rtol=0, atol=1e-9)


def test_very_fine_load_steps_with_default_limits(exact):
    design = sculpted(exact, frame(exact), 1000.0)
    run_case(exact.with_changes(fidelity={"load_steps": 1000}), design, {Status.CONVERGED})


def test_zero_load_stays_put(exact):
    result = run_case(exact, sculpted(exact, frame(exact), 0.0), {Status.CONVERGED})
    assert np.all(result.displacements == 0.0)


def test_deadline_mid_path_leaves_a_sound_partial_path(exact, monkeypatch):
    """The deadline passes after 25 Newton iterations (a counting clock, not the wall clock)."""
    design = sculpted(exact, frame(exact), 1000.0)
    CountingClock.install(monkeypatch)
    result = analyze(exact.with_changes(fidelity={"load_steps": 200}), design, deadline=25.5)
    assert result.status is Status.TIMEOUT, result.reason
    assert result.newton_iterations == 25
    assert np.all(np.isfinite(result.path)) and 0.0 < result.load_reached < 1.0
    assert len(result.path) == len(result.load_factors) == len(result.displacements)
