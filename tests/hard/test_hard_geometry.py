"""Hard cases: geometry the masks and the smoothing can produce.

Each test is one named case of the catalogue in docs/accuracy.md. The I-shaped
"frame" (two flanges joined by a central column, sculpted cell by cell on the
paper scene) is the base of most of them.
"""

import os

import numpy as np
import pytest

from solver import Design, Scene, Status
from solver.geometry.elements import build_element_geometry

from hardcase import cell_area_fractions, cell_index, interior_angles, run_case, sculpted
from helpers import config_path

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.fixture(scope="module")
def paper():
    return Scene.from_yaml(config_path("scenes", "paper2016.yaml"))


@pytest.fixture(scope="module")
def exact(paper):
    """The paper scene that keeps exactly the sculpted cells (no removal of unaffected cells)."""
    return paper.with_changes(smoothing={"remove_unaffected_cells": False})


def frame(scene):
    """Bottom and top flanges (2 rows each) and a 5-column central web: bool (c,)."""
    row, col = cell_index(scene.mesh)
    return (row <= 1) | (row >= 23) | ((col >= 22) & (col <= 26))


def input_displacement(result, scene):
    node = np.argmin(np.linalg.norm(result.nodes - np.asarray(scene.input_point), axis=1))
    return result.displacements[-1][node]


def test_slivers_after_smoothing_are_dropped_by_the_area_guard(paper):
    # A cell under the top-left support, hanging by one edge: its top vertex is
    # supported (frozen) while smoothing pulls the others in, leaving 3 % of its area.
    design = Design.from_yaml(os.path.join(HERE, "designs", "sliver.yaml"))
    unguarded = run_case(paper.with_changes(smoothing={"min_cell_area": 0.0}), design, {Status.CONVERGED})
    fractions = cell_area_fractions(unguarded, paper)
    assert 0.0 < fractions.min() < 0.05  # the sliver exists, positive, and the analysis survives it
    guarded = run_case(paper, design, {Status.CONVERGED})
    assert len(guarded.cells) == len(unguarded.cells) - 1  # exactly the sliver is dropped
    assert cell_area_fractions(guarded, paper).min() >= paper.smoothing.min_cell_area
    # The dropped sliver is stiffness the structure barely had.
    moved = np.linalg.norm(unguarded.path[-1] - unguarded.path[0])
    assert np.linalg.norm(guarded.path[-1] - unguarded.path[-1]) < 0.05 * moved


def test_strongly_concave_cells_get_positive_sub_triangles(paper):
    design = Design.from_yaml(os.path.join(HERE, "designs", "concave.yaml"))
    result = run_case(paper, design, {Status.CONVERGED})
    assert interior_angles(result.nodes, result.cells).max() > 200.0
    geometry = build_element_geometry(result.nodes, result.cells, 3, True)
    assert not np.any(geometry.bad_cells)
    assert np.all(geometry.weights > 0.0)
    # Both load directions at the extreme of the design space converge too.
    for load in (2000.0, -2000.0):
        run_case(paper, Design(design.masks, load), {Status.CONVERGED})


def test_one_cell_wide_hinge_is_more_compliant_than_the_full_web(exact):
    row, col = cell_index(exact.mesh)
    full = frame(exact)
    hinge = full & ~((row >= 12) & (row <= 13) & (col != 23) & (col != 24))  # one cell in rows 12 and 13
    assert [np.sum(hinge & (row == j) & (col >= 20) & (col <= 28)) for j in (12, 13)] == [1, 1]
    stiff = run_case(exact, sculpted(exact, full, 100.0), {Status.CONVERGED})
    soft = run_case(exact, sculpted(exact, hinge, 100.0), {Status.CONVERGED})
    # Removing material never stiffens a structure at the load point (small load,
    # nearly linear): the work of the load grows.
    assert input_displacement(soft, exact)[0] > input_displacement(stiff, exact)[0] > 0.0
    # The hinge concentrates rotation: the output moves markedly more.
    assert np.linalg.norm(soft.path[-1] - soft.path[0]) > 1.2 * np.linalg.norm(stiff.path[-1] - stiff.path[0])
    for load in (2000.0, -2000.0):  # extreme load through a one-cell hinge
        run_case(exact, sculpted(exact, hinge, load), {Status.CONVERGED, Status.NOT_CONVERGED,
                                                         Status.INVERTED_ELEMENT})


def test_cell_hanging_by_one_edge_carries_no_load(exact):
    row, col = cell_index(exact.mesh)
    keep = frame(exact) | ((row == 16) & (col == 28))  # shares one edge with the web
    bare = run_case(exact, sculpted(exact, frame(exact), 100.0), {Status.CONVERGED})
    hanging = run_case(exact, sculpted(exact, keep, 100.0), {Status.CONVERGED})
    assert len(hanging.cells) == len(bare.cells) + 1
    assert cell_area_fractions(hanging, exact).min() >= exact.smoothing.min_cell_area
    # A dangling cell only changes the smoothing of the web next to it.
    u0, u1 = input_displacement(bare, exact), input_displacement(hanging, exact)
    assert abs(u1[0] / u0[0] - 1.0) < 0.01


@pytest.mark.parametrize("port", ["input", "output"])
def test_port_cut_off_is_infeasible_before_any_fe_work(exact, port):
    row, col = cell_index(exact.mesh)
    keep = frame(exact)
    if port == "input":
        keep &= ~((row <= 1) & (col >= 20) & (col <= 28))  # cut the bottom flange around the input
    else:
        keep &= ~((row >= 23) & (col >= 20) & (col <= 28))
    result = run_case(exact, sculpted(exact, keep, 500.0), {Status.INFEASIBLE})
    assert f"{port} port" in result.reason
    assert result.newton_iterations == 0 and len(result.path) == 0


def test_all_void_design_is_infeasible(paper):
    x0, y0, x1, y1 = paper.mesh.bounds
    mask = [[(x0 + x1) / 2, (y0 + y1) / 2, 100.0, 0, 0]]
    result = run_case(paper, Design(mask, 500.0), {Status.INFEASIBLE})
    assert "no material" in result.reason


def test_all_solid_design(paper):
    # With the paper's removal of unaffected cells a solid region is hollowed to a
    # ring; the clamped corners then separate the input's flange from the output's,
    # so the output port does not move at all.
    ring = run_case(paper, Design(np.zeros((0, 5)), 2000.0), {Status.CONVERGED})
    assert np.all(ring.path == ring.path[0])
    # Without the removal the solid block shears: small load, linear response.
    block = paper.with_changes(smoothing={"remove_unaffected_cells": False})
    one = run_case(block, Design(np.zeros((0, 5)), 50.0), {Status.CONVERGED})
    two = run_case(block, Design(np.zeros((0, 5)), 100.0), {Status.CONVERGED})
    # Smoothing only rounds the block's outer corners: the whole region stays solid
    # to within the boundary cells' share. The ring keeps little more than those.
    border = np.count_nonzero(np.bincount(paper.mesh.cells.ravel(), minlength=len(paper.mesh.nodes))[paper.mesh.cells].min(axis=1) < 3)
    share = border / len(paper.mesh.cells)
    assert one.volume_fraction > 1.0 - share
    assert ring.volume_fraction < 2.0 * share
    u1, u2 = one.path[-1] - one.path[0], two.path[-1] - two.path[0]
    assert u1[0] > 0.0  # the top follows the bottom's push
    # Mirror symmetry of the scene: u_x is odd in the load (linear at small load),
    # u_y even (quadratic, a purely geometric-nonlinear effect).
    assert abs(u2[0] / (2.0 * u1[0]) - 1.0) < 1e-3
    assert abs(u2[1] / (4.0 * u1[1]) - 1.0) < 0.05
