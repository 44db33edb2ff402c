"""Cantilevers against beam theory and the Bisshopp–Drucker elastica; convergence."""

import numpy as np
import pytest

from solver import Design, Status, analyze

from helpers import cantilever_scene

# Bisshopp & Drucker (1945): tip deflection v/L and axial shortening u/L of an
# inextensible cantilever under a dead transverse tip load, alpha = P L^2 / EI.
ELASTICA = {1.0: (0.30172, 0.05643), 2.0: (0.49346, 0.16064), 5.0: (0.71379, 0.38763)}


def _bending(scene, h):
    E_plane = scene.E / (1.0 - scene.nu**2)
    return E_plane * scene.thickness * h**3 / 12.0


def _timoshenko_tip(scene, L, h, P):
    G = scene.E / (2.0 * (1.0 + scene.nu))
    return P * L**3 / (3.0 * _bending(scene, h)) + P * L / (5.0 / 6.0 * G * scene.thickness * h)


def _tip(scene, P):
    result = analyze(scene, Design(np.zeros((0, 5)), P))
    assert result.status is Status.CONVERGED, result.reason
    return result.path[-1] - result.path[0]


def test_small_load_cantilever_matches_beam_theory():
    scene, L, h = cantilever_scene(60, 6, 1.0, load_steps=2)
    P = 0.5
    ratio = _tip(scene, P)[1] / _timoshenko_tip(scene, L, h, P)
    # Linearly complete elements converge from below; 6 cells through the depth is within 3 %.
    assert 0.97 < ratio < 1.0


def test_mesh_refinement_converges_to_beam_theory():
    errors = []
    for cells_x, cells_y, radius in [(20, 2, 3.0), (40, 4, 1.5), (80, 8, 0.75)]:
        scene, L, h = cantilever_scene(cells_x, cells_y, radius, load_steps=1)
        P = 0.5
        errors.append(1.0 - _tip(scene, P)[1] / _timoshenko_tip(scene, L, h, P))
    assert errors[0] > errors[1] > errors[2] > 0
    rate = np.log2(errors[1] / errors[2])
    assert rate > 1.5  # about second order in the cell size for the deflection


@pytest.mark.parametrize("alpha", sorted(ELASTICA))
def test_large_deflection_matches_bisshopp_drucker(alpha):
    scene, L, h = cantilever_scene(60, 6, 1.0, load_steps=20)
    P = alpha * _bending(scene, h) / L**2
    tip = _tip(scene, P)
    v_ref, u_ref = ELASTICA[alpha]
    assert abs(tip[1] / L / v_ref - 1.0) < 0.03
    # The axial shortening is second order in the deflection: looser, and still checked.
    assert abs(-tip[0] / L / u_ref - 1.0) < 0.05


def test_quadrature_refinement_reduces_consistency_error(paper_scene):
    """Without the correction, more points per sub-triangle give a smaller patch error."""
    from solver.geometry.continuum import build_continuum
    from solver.geometry.elements import build_element_geometry
    from solver.mechanics.assembly import assemble, dof_layout
    from solver.mechanics.material import lame

    from helpers import grid_masks

    scene = paper_scene.with_changes(smoothing={"remove_unaffected_cells": False})
    continuum, _ = build_continuum(scene, grid_masks(5, 4, (0, 0, 43.3, 38), 2.2))
    sides = np.sort(np.stack([continuum.cells, np.roll(continuum.cells, -1, axis=1)], 2).reshape(-1, 2), 1)
    unique, counts = np.unique(sides, axis=0, return_counts=True)
    fixed = np.zeros((len(continuum.nodes), 2), dtype=bool)
    fixed[np.unique(unique[counts == 1])] = True
    layout = dof_layout(continuum.cells, fixed)
    F0 = np.array([[1.1, 0.1], [0.0, 0.95]])
    u = (continuum.nodes @ (F0 - np.eye(2)).T).ravel()
    mu, lam = lame(scene.E, scene.nu)
    errors = []
    for points in (1, 3, 12, 25):
        g = build_element_geometry(continuum.nodes, continuum.cells, points, False)
        f_int = assemble(layout, u, g.dNdX, g.weights, mu, lam, True)[1]
        errors.append(np.abs(f_int[layout.free]).max() / np.abs(f_int).max())
    assert errors[0] > errors[1] > errors[2] > errors[3] > 1e-9
    corrected = build_element_geometry(continuum.nodes, continuum.cells, 3, True)
    f_int = assemble(layout, u, corrected.dNdX, corrected.weights, mu, lam, True)[1]
    assert np.abs(f_int[layout.free]).max() / np.abs(f_int).max() < 1e-3 * errors[3]
