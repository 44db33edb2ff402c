"""Coulomb friction: slip kinematics, tangents, sliding and sticking, pruning."""

import time

import numpy as np
import pytest

import solver.contact._disc_kernels as kernels
import solver.contact.discs as contact_module
from solver import Design, Scene, Status, analyze
from solver.contact.discs import DiscMotion, friction_contact_numpy, normal_contact_numpy
from solver.geometry.continuum import build_continuum
from solver.inputs.scene import Obstacle
from solver.stepping.contact_stepping import ContactStepping
from solver.stepping.loop import step_loads
from test_contact import (
    TIP, NO_MASKS, _equilibrium_errors, _lever_setup, _perturbed_contact, _tangent_error, active_discs, build_system,
    cantilever, internal_forces,
)


# -- the slip measure ------------------------------------------------------------------------


def _tangential_gap(a, b, use_numba, anchor_xi=0.5, anchor_theta=np.pi / 2):
    """g_T of one edge a -> b against the unit disc at the origin, anchored at (xi, theta)."""
    x = np.array([a, b], dtype=float)
    edges = np.array([[0, 1]])
    dofs = np.array([[0, 1, 2, 3]])
    slots = -np.ones((1, 16), dtype=np.int64)
    one = np.zeros(1, dtype=np.int64)
    discs = np.array([[0.0, 0.0, 1.0]])
    eps, w = np.array([1000.0]), np.array([1.0])
    out = dict(gap=np.zeros(1), pressure=np.zeros(1), normal=np.zeros((1, 2)), dist=np.zeros(1),
               xi=np.zeros(1), regime=np.zeros(1, dtype=np.int8), active=np.zeros(1, dtype=bool))
    normal = kernels.normal_contact if use_numba else normal_contact_numpy
    normal(x, discs, edges, dofs, slots, one, one, eps, w, np.zeros(1), np.zeros(1, dtype=np.int8),
           np.zeros(4), np.zeros(0), out["gap"], out["pressure"], out["normal"], out["dist"], out["xi"],
           out["regime"], out["active"])
    assert out["active"][0] and out["regime"][0] == kernels.INTERIOR
    tau, trial, theta, slip = np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1, dtype=bool)
    friction = kernels.friction_contact if use_numba else friction_contact_numpy
    friction(x, discs, edges, dofs, slots, one, one, eps, w, out["active"], out["pressure"], out["normal"],
             out["dist"], out["xi"], out["regime"], out["gap"], np.zeros(1), np.array([anchor_xi]),
             np.array([anchor_theta]), np.zeros(1, dtype=np.int8), np.zeros(1, dtype=np.int8), 0.5, 1.0,
             np.zeros(4), np.zeros(0), tau, trial, slip, theta, np.zeros((1, 4)))
    return trial[0] / eps[0]  # lam_t = 0 and eps_t = eps


@pytest.mark.parametrize("use_numba", [True, False])
def test_slip_is_measured_against_the_disc(use_numba):
    """An edge touching the unit disc at its top (material above), anchored at its middle."""
    L, depth, s, phi = 2.0, 1e-3, 0.1, 0.05
    a, b = np.array([-L / 2, 1 - depth]), np.array([L / 2, 1 - depth])
    assert _tangential_gap(a, b, use_numba) == pytest.approx(0.0, abs=1e-12)
    # Sliding along the edge: the material moves by s over the disc.
    assert abs(_tangential_gap(a + [s, 0], b + [s, 0], use_numba)) == pytest.approx(s, rel=1e-9)
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    # Sliding around the disc: the same material point carried along the circle, R phi.
    assert abs(_tangential_gap(rot @ a, rot @ b, use_numba)) == pytest.approx(phi, rel=1e-6)
    # Rolling: carried around, then moved back along the edge by R phi. No slip.
    along = rot @ np.array([1.0, 0.0]) * phi
    assert _tangential_gap(rot @ a + along, rot @ b + along, use_numba) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("mode", ["stick", "slip", "mixed"])
def test_friction_tangent_matches_finite_differences(mode):
    term, layout, state, u = _perturbed_contact(seed=9, mu=0.3)
    ev = term.evaluate(u, state)
    if mode == "stick":
        state.lam_t[:] = 0.0
    elif mode == "slip":
        state.lam_t[:] = 3.0 * 0.3 * ev.pressure
    ev = term.evaluate(u, state)
    on = ev.active & (state.anchor == ev.regime)
    assert ev.friction and on.any()
    if mode == "stick":
        assert not ev.slip.any()
    elif mode == "slip":
        assert ev.slip[on].all()
    else:
        assert ev.slip[on].any() and (~ev.slip[on]).any()
    assert _tangent_error(term, layout, state, u) < 1e-7


def test_zero_friction_runs_no_friction_code(monkeypatch):
    def forbidden(*args):
        raise AssertionError("the friction kernel ran with mu = 0")

    monkeypatch.setattr(kernels, "friction_contact", forbidden)
    monkeypatch.setattr(contact_module, "friction_contact_numpy", forbidden)
    continuum, edges, vertex, centre = _lever_setup(0.3, 50.0)
    result = analyze(cantilever(obstacles=[(centre, 50.0)], mu=0.0), Design(NO_MASKS, 50.0))
    assert result.ok and result.effects["friction"] is False and "friction" not in result.timings


# -- sliding, sticking ---------------------------------------------------------------------------


def _block(nx, ny, mu, steps, radius, obstacle_x, motion_points):
    """An elastic block fixed at the bottom and a rigid disc moved along a polyline."""
    width = nx * np.sqrt(3.0)
    scene = Scene.from_mapping({
        "domain": {"cells_x": nx, "cells_y": ny, "cell_radius": 1.0},
        "supports": [{"box": [-1, -1, width + 1, 0.3], "fix": "xy"}],
        "input": {"point": [0.0, 0.0]}, "output": {"point": [width, 0.0]},
        "smoothing": {"passes": 1, "remove_unaffected_cells": False},  # one pass flattens the top
        "effects": {"geometric_nonlinearity": False, "contact": "on", "friction": mu},
        "fidelity": {"load_steps": steps, "residual_tol": 1e-6},
    })
    continuum, _ = build_continuum(scene, NO_MASKS)
    top = continuum.nodes[:, 1].max()
    scene = scene.with_changes(obstacles=(Obstacle((obstacle_x(width), top + radius + 0.002), radius),))
    knots, offsets = zip(*motion_points)
    motion = DiscMotion(np.array(knots), np.array(offsets, dtype=float)[:, None, :])
    system, continuum = build_system(scene, Design(NO_MASKS, 0.0), motion)
    stepped = step_loads(system, scene, time.monotonic() + 120, ContactStepping())
    assert stepped.status is Status.CONVERGED, stepped.reason
    return np.array(stepped.factors), stepped.displacements, stepped.history, continuum, system


@pytest.mark.parametrize("mu", [0.3, 0.0])
def test_steady_sliding_gives_tangential_over_normal_force_mu(mu):
    """Ironing: press a R = 20 mm disc 0.1 mm into the block, then slide it 10 mm.

    On an elastic (non-dissipative) block the work of the tangential force in steady
    sliding is the frictional dissipation, so F_t / F_n -> mu, and 0 when frictionless.
    """
    factors, _, history, _, _ = _block(
        30, 12, mu, 40, 20.0, lambda width: width / 2 - 5.0,
        [(0.0, (0.0, 0.0)), (0.2, (0.0, -0.1)), (1.0, (10.0, -0.1))],
    )
    force = np.array([level.force[0] for level in history])  # on the disc: friction opposes +x
    steady = factors >= 0.6
    ratio = -force[steady, 0] / force[steady, 1]
    assert np.all(force[steady, 1] > 100.0)
    if mu > 0:
        assert np.all(np.abs(ratio / mu - 1.0) < 0.02)
        assert all(level.stick[0] == 2 for level, ok in zip(history, steady) if ok)
    else:
        assert np.all(np.abs(ratio) < 0.005)


def test_stick_case_shows_no_slip():
    """Press, then shift the disc by 0.05 mm with mu = 2: the material must follow it."""
    shift = 0.05
    results = {}
    for mu in (2.0, 0.0):
        factors, displacements, history, continuum, _ = _block(
            24, 10, mu, 10, 20.0, lambda width: width / 2,
            [(0.0, (0.0, 0.0)), (0.5, (0.0, -0.1)), (1.0, (shift, -0.1))],
        )
        x = continuum.nodes
        top = np.flatnonzero(x[:, 1] > x[:, 1].max() - 0.3)
        node = top[np.argmin(np.abs(x[top, 0] - x[:, 0].max() / 2))]
        pressed = int(np.argmin(np.abs(factors - 0.5)))
        moved = displacements[-1].reshape(-1, 2)[node, 0] - displacements[pressed].reshape(-1, 2)[node, 0]
        results[mu] = moved, history
    moved, history = results[2.0]
    assert moved == pytest.approx(shift, rel=0.01)  # the material point under the disc went along
    assert all(level.stick[0] == 1 for level in history if level.active[0])
    force = np.array([level.force[0] for level in history if level.active[0]])
    assert np.all(np.abs(force[:, 0]) < 2.0 * force[:, 1])
    assert abs(results[0.0][0]) < 0.05 * shift  # frictionless: the disc slides over it


def test_block_sticks_below_mu_n_and_slides_at_mu_n():
    """Statics of Coulomb friction, with the forces from the block's own equilibrium.

    A R = 20 mm disc is pressed 0.1 mm into an elastic block (fixed at its bottom), then
    moved sideways by 0.2 mm. Below the limit the block is a linear spring,
    F_t = k s, so Coulomb predicts the stick limit s* = mu N / k: below it the contact
    sticks with F_t < mu N, above it the disc slides with F_t = mu N. The forces on the
    disc are the sums of the internal forces over the free nodes (no external load), not
    what the contact term reports.
    """
    mu, press, shift, start = 0.3, 0.1, 0.2, 0.25
    factors, displacements, history, continuum, system = _block(
        24, 10, mu, 24, 20.0, lambda width: width / 2,
        [(0.0, (0.0, 0.0)), (start, (0.0, -press)), (1.0, (shift, -press))],
    )
    free = ~continuum.fixed
    on_disc = np.array([(internal_forces(system, u).reshape(-1, 2) * free).sum(axis=0) for u in displacements])
    tangential, normal = on_disc[:, 0], -on_disc[:, 1]
    s = shift * np.clip((factors - start) / (1.0 - start), 0.0, None)
    first = int(np.argmax(s > 0))
    k = tangential[first] / s[first]  # the block's tangential stiffness, from the first sideways level
    s_star = mu * normal[first] / k
    assert 0.1 * shift < s_star < 0.5 * shift  # premise: the shift passes the stick limit
    stick = (s > 0) & (s < 0.9 * s_star)
    slide = s > 1.1 * s_star
    assert stick.sum() >= 3 and slide.sum() >= 10
    # Near the limit the rim of the contact patch slips first (partial slip, flag 2).
    assert all(history[i].stick[0] == 1 for i in np.flatnonzero(stick & (s < 0.7 * s_star)))
    np.testing.assert_allclose(tangential[stick], k * s[stick], rtol=0.01)  # linear below the limit
    assert np.all(tangential[stick] < mu * normal[stick])
    assert all(history[i].stick[0] == 2 for i in np.flatnonzero(slide))
    np.testing.assert_allclose(tangential[slide] / normal[slide], mu, rtol=0.02)
    assert np.all(tangential <= mu * normal * (1 + 1e-6) + 1e-9)  # never beyond the friction cone


def test_frictional_global_equilibrium_at_every_level():
    """Supports + applied load = force on the disc at every level, with friction acting."""
    design = Design(NO_MASKS, 300.0)
    continuum, edges, vertex, centre = _lever_setup(0.3, 50.0)
    scene = cantilever(obstacles=[(centre, 50.0)], mu=0.5, nonlinear=True,
                       fidelity={"load_steps": 10, "residual_tol": 1e-12})
    result = analyze(scene, design)
    assert result.ok and result.effects["friction"] is True and active_discs(result).any()
    assert _equilibrium_errors(result, scene, design).max() < 1e-8


# -- effects and pruning ---------------------------------------------------------------------------


def test_friction_runs_with_the_unsymmetric_solver():
    continuum, edges, vertex, centre = _lever_setup(0.3, 50.0)
    result = analyze(cantilever(obstacles=[(centre, 50.0)], mu=0.5, nonlinear=True), Design(NO_MASKS, 300.0))
    assert result.ok and result.effects["friction"] is True and result.timings["friction"] > 0.0
    stick = [int(level.stick[0]) for level in result.contact if level.active[0]]
    assert stick and set(stick) <= {1, 2}


def test_friction_without_active_contact_is_pruned(monkeypatch):
    """A disc above the beam, which bends away from it: friction can never act."""
    above = [((20.8, 4.75 + 0.3 + 2.0), 2.0)]
    design = Design(NO_MASKS, 300.0)
    frictionless = analyze(cantilever(load_point=TIP, obstacles=above, nonlinear=True, mu=0.0), design)
    frictional = analyze(cantilever(load_point=TIP, obstacles=above, nonlinear=True, mu=0.5), design)
    ran = {k: frictional.effects[k] for k in ("geometric_nonlinearity", "contact", "friction")}
    assert frictional.ok and ran == {"geometric_nonlinearity": True, "contact": True, "friction": False}
    assert frictional.path.tobytes() == frictionless.path.tobytes()
    assert frictional.displacements.tobytes() == frictionless.displacements.tobytes()
    # What the pruning saves in time is measured by benchmarks/bench_pruning.py.


def test_pruning_keeps_the_frictional_path_bitwise_with_active_contact(monkeypatch):
    """Far discs pruned or not, with friction acting on a touched disc: the same bytes."""
    continuum, edges, vertex, centre = _lever_setup(0.3, 50.0)
    far = [((200.0 + 20.0 * k, 300.0), 5.0) for k in range(10)]  # beyond any reach of the beam
    scene = cantilever(obstacles=[(centre, 50.0)] + far, mu=0.5, nonlinear=True)
    design = Design(NO_MASKS, 300.0)
    pruned = analyze(scene, design)
    monkeypatch.setattr(contact_module, "PRUNE", False)  # every pair, no broad phase
    unpruned = analyze(scene, design)
    assert pruned.ok and pruned.effects["friction"] is True and active_discs(pruned)[:, 0].any()
    assert unpruned.ok and unpruned.effects == pruned.effects
    assert unpruned.path.tobytes() == pruned.path.tobytes()
    assert unpruned.displacements.tobytes() == pruned.displacements.tobytes()
    assert unpruned.newton_iterations == pruned.newton_iterations
