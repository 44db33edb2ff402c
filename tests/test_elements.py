"""Element precomputation: sub-triangulation, quadrature, corrected MVC gradients."""

import dataclasses
import math
import warnings

import numpy as np
import pytest

from solver.geometry import elements
from solver.geometry.elements import (
    ElementGeometry,
    _kernel_centre,
    _kernel_centre_numpy,
    boundary_shape_integrals,
    build_element_geometry,
    regular_hexagon,
)
from solver.geometry.mvc import mvc

CELLS = {
    "regular": regular_hexagon(),
    "irregular convex": np.array([(0, 0), (1.5, -0.3), (2.4, 0.8), (2.1, 2), (0.7, 2.3), (-0.4, 1.1)], float),
    "concave": np.array([(0, 0), (2, 0), (2.2, 1), (2, 2), (1, 1.2), (0, 2)], float),
    "L-shape": np.array([(0, 0), (2, 0), (2, 0.5), (0.5, 0.5), (0.5, 2), (0, 2)], float),
    "arrow": np.array([(0, 0), (1, 0.8), (2, 0), (2, 2), (1, 2.8), (0, 2)], float),
    # Not star-shaped: no point sees both arm tips.
    "U-shape": np.array([(0, 0), (3, 0), (3, 3), (2.8, 0.2), (0.2, 0.2), (0, 3)], float),
}
CONCAVE = ("concave", "L-shape", "arrow", "U-shape")
HEXAGON = [list(range(6))]


def honeycomb(nx=25, ny=25, a=1.0):
    """Pointy-top honeycomb in the HoneyMesher layout (paper-notes.md §1.2).

    Even cell rows hold nx cells, odd rows nx - 1; cells are [UR, top, UL, LL,
    bottom, LR]. Returns nodes ((2 nx + 1)(ny + 1), 2) and cells (c, 6).
    """
    i, j = np.meshgrid(np.arange(2 * nx + 1), np.arange(ny + 1))
    x = i * a * math.sqrt(3) / 2
    y = a * (1.5 * j + 0.25 * (-1.0) ** (i + j))
    nodes = np.column_stack([x.ravel(), y.ravel()])
    width = 2 * nx + 1
    cells = []
    for row in range(ny):
        middles = 2 * np.arange(nx) + 1 if row % 2 == 0 else 2 * np.arange(1, nx)
        low, high = row * width, (row + 1) * width
        for m in middles:
            cells.append([high + m + 1, high + m, high + m - 1, low + m - 1, low + m, low + m + 1])
    return nodes, np.array(cells)


def jittered_honeycomb(nx=8, ny=8, amplitude=0.25, seed=7):
    """Honeycomb with seeded random node shifts: many concave cells."""
    nodes, cells = honeycomb(nx, ny)
    rng = np.random.default_rng(seed)
    return nodes + rng.uniform(-amplitude, amplitude, nodes.shape), cells


def shoelace(polygon):
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def inside(polygon, x):
    """Even-odd point-in-polygon test, (q, 2) -> (q,) bool."""
    result = np.zeros(len(x), dtype=bool)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        crosses = (a[1] > x[:, 1]) != (b[1] > x[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[0] + (x[:, 1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        result ^= crosses & (x[:, 0] < x_cross)
    return result


def edge_integrals(polygons):
    """oint_dE N_i n ds, edge by edge: the analytic reference (c, n, 2).

    On a straight edge of length L with outward unit normal n the shape functions are
    the linear hats of its two end vertices, so each end vertex gets (L / 2) n.
    """
    polygons = np.asarray(polygons, dtype=float)
    out = np.zeros_like(polygons)
    n = polygons.shape[1]
    for i in range(n):
        a, b = polygons[:, i], polygons[:, (i + 1) % n]
        d = b - a
        length = np.linalg.norm(d, axis=1, keepdims=True)
        normal = np.column_stack([d[:, 1], -d[:, 0]]) / length  # material on the left (CCW)
        out[:, i] += 0.5 * length * normal
        out[:, (i + 1) % n] += 0.5 * length * normal
    return out


def test_boundary_shape_integrals_match_the_edge_by_edge_reference():
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    # By hand: each corner of the unit square gets half of its two sides' outward normals.
    np.testing.assert_allclose(edge_integrals(square)[0], [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    polygons = np.stack([CELLS[name] for name in CELLS])
    np.testing.assert_allclose(boundary_shape_integrals(polygons), edge_integrals(polygons), atol=1e-14)


def divergence_errors(geometry, polygons):
    """Per cell: max_i |sum_q dN_i w_q - oint N_i n ds| / max_i |oint N_i n ds|."""
    exact = edge_integrals(polygons)  # (c, n, 2)
    integrated = np.einsum("cqid,cq->cid", geometry.dNdX, geometry.weights)
    return np.abs(integrated - exact).max(axis=(1, 2)) / np.abs(exact).max(axis=(1, 2))


def single(name, points=3, correction=True):
    return build_element_geometry(CELLS[name], HEXAGON, points, correction)


# --- layout and helpers -------------------------------------------------------


def test_regular_hexagon_order_matches_mesh_convention():
    hexagon = regular_hexagon(2.0, (1.0, -1.0))
    np.testing.assert_allclose(hexagon[0], [1.0 + math.sqrt(3), 0.0], atol=1e-15)  # upper right
    np.testing.assert_allclose(hexagon[1], [1.0, 1.0], atol=1e-15)  # top
    np.testing.assert_allclose(hexagon[4], [1.0, -3.0], atol=1e-15)  # bottom
    assert shoelace(hexagon) == pytest.approx(6 * math.sqrt(3), rel=1e-14)  # CCW
    nodes, cells = honeycomb()
    first = nodes[cells[0]]
    np.testing.assert_allclose(regular_hexagon(1.0, first.mean(axis=0)), first, atol=1e-14)


def test_honeycomb_25x25():
    nodes, cells = honeycomb()
    assert cells.shape == (613, 6) and nodes.shape == (1326, 2)
    assert cells[0].tolist() == [53, 52, 51, 0, 1, 2]
    geometry = build_element_geometry(nodes, cells)
    cell_area = 1.5 * math.sqrt(3)
    assert not geometry.bad_cells.any() and not geometry.ear_clipped.any()
    np.testing.assert_allclose(geometry.area, cell_area, rtol=1e-13)
    np.testing.assert_allclose(geometry.weights.sum(axis=1), cell_area, rtol=1e-13)
    np.testing.assert_allclose(geometry.min_subtriangle_fraction, 1 / 6, rtol=1e-12)
    assert geometry.dNdX.shape == (613, 18, 6, 2) and geometry.points.shape == (613, 18, 2)
    assert divergence_errors(geometry, nodes[cells]).max() < 1e-13


# --- sub-triangulation and weights ---------------------------------------------


@pytest.mark.parametrize("points", [1, 3, 25])
@pytest.mark.parametrize("name", list(CELLS))
def test_weights_integrate_area_with_points_inside(name, points):
    polygon = CELLS[name]
    geometry = single(name, points)
    assert not geometry.bad_cells[0]
    assert geometry.area[0] == pytest.approx(shoelace(polygon), rel=1e-14)
    assert abs(geometry.weights.sum() / shoelace(polygon) - 1.0) < 1e-13
    assert np.all(geometry.weights > 0)
    assert inside(polygon, geometry.points[0]).all()
    assert geometry.weights.shape == (1, 6 * points)


def test_l_shape_fan_from_kernel_point_not_vertex_mean():
    polygon = CELLS["L-shape"]
    # Premise: the vertex mean lies outside the kernel, giving an inverted fan
    # triangle (solver-techniques.md §4: area -0.25).
    mean = polygon.mean(axis=0)
    fan_areas = [shoelace(np.array([mean, a, b])) for a, b in zip(polygon, np.roll(polygon, -1, 0))]
    assert min(fan_areas) == pytest.approx(-0.25, rel=1e-12)
    geometry = single("L-shape")
    assert not geometry.ear_clipped[0] and not geometry.bad_cells[0]
    # The kernel is the square [0, 0.5]^2; its centre (0.25, 0.25) gives a
    # smallest fan triangle over an inner edge of length 1.5 at depth 0.25:
    # 0.5 * 1.5 * 0.25 = 0.1875, over the area 1.75.
    assert geometry.min_subtriangle_fraction[0] == pytest.approx(0.1875 / 1.75, rel=1e-12)


def test_kernel_centre_known_cases():
    polygons = np.stack([CELLS["L-shape"], regular_hexagon(2.0)])
    perimeter = np.array([8.0, 12.0])
    for solver in (_kernel_centre, _kernel_centre_numpy):
        centre, depth = solver(polygons, perimeter)
        np.testing.assert_allclose(centre, [[0.25, 0.25], [0.0, 0.0]], atol=1e-14)
        np.testing.assert_allclose(depth, [0.25, math.sqrt(3)], rtol=1e-14)
    _, depth = _kernel_centre(CELLS["U-shape"][None], np.array([12.0]))
    assert depth[0] < 0  # empty kernel


def test_kernel_centre_compiled_matches_numpy_twin():
    nodes, cells = jittered_honeycomb(amplitude=0.4)
    polygons = np.concatenate([nodes[cells], np.stack(list(CELLS.values()))])
    polygons -= polygons.mean(axis=1, keepdims=True)
    edges = np.roll(polygons, -1, axis=1) - polygons
    perimeter = np.linalg.norm(edges, axis=-1).sum(axis=1)
    centre, depth = _kernel_centre(polygons, perimeter)
    centre_ref, depth_ref = _kernel_centre_numpy(polygons, perimeter)
    np.testing.assert_allclose(centre, centre_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(depth, depth_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("shift", range(6))
def test_non_star_shaped_cell_is_ear_clipped(shift):
    # Every starting vertex, so that all diagonal triangulations get exercised.
    polygon = np.roll(CELLS["U-shape"], shift, axis=0)
    geometry = build_element_geometry(polygon, HEXAGON, 3)
    assert geometry.ear_clipped[0] and not geometry.bad_cells[0]
    assert abs(geometry.weights.sum() / shoelace(polygon) - 1.0) < 1e-13
    assert np.all(geometry.weights > 0) and inside(polygon, geometry.points[0]).all()
    assert geometry.min_subtriangle_fraction[0] > 0.05
    assert divergence_errors(geometry, polygon[None])[0] < 1e-13


def test_sliver_fan_replaced_only_by_a_better_triangulation():
    # A hexagon with one very short edge: its fan triangle is a sliver.
    polygon = regular_hexagon()
    polygon[1] = polygon[0] + 0.01 * (polygon[1] - polygon[0])
    local = polygon - polygon.mean(axis=0)
    centre, _ = _kernel_centre(local[None], np.array([6.0]))
    fan = [shoelace(np.array([centre[0], a, b])) for a, b in zip(local, np.roll(local, -1, 0))]
    fan_fraction = min(fan) / shoelace(polygon)
    assert fan_fraction < 0.02  # takes the fallback path
    geometry = build_element_geometry(polygon, HEXAGON, 3)
    assert geometry.min_subtriangle_fraction[0] >= fan_fraction
    assert abs(geometry.weights.sum() / shoelace(polygon) - 1.0) < 1e-13


def test_fallback_keeps_a_fan_that_beats_every_triangulation(monkeypatch):
    # Force every cell through the comparison. On a regular hexagon the fan's
    # smallest triangle is 1/6 of the cell; the best diagonal triangulation,
    # once its two largest triangles are halved, has only 1/12.
    monkeypatch.setattr(elements, "FAN_GOOD_FRACTION", 1.0)
    regular = single("regular")
    assert not regular.ear_clipped[0]
    assert regular.min_subtriangle_fraction[0] == pytest.approx(1 / 6, rel=1e-12)
    assert single("U-shape").ear_clipped[0]


# --- gradients ----------------------------------------------------------------


@pytest.mark.parametrize("points", [1, 3, 25])
@pytest.mark.parametrize("name", list(CELLS))
def test_divergence_consistency_with_correction(name, points):
    geometry = single(name, points)
    assert divergence_errors(geometry, CELLS[name][None])[0] < 1e-13


@pytest.mark.parametrize("name", CONCAVE)
def test_divergence_consistency_fails_without_correction(name):
    # solver-techniques.md §4 reports 1e-2 for 3 points on these cells.
    geometry = single(name, 3, correction=False)
    assert divergence_errors(geometry, CELLS[name][None])[0] > 1e-6


@pytest.mark.parametrize("points", [3, 25])
@pytest.mark.parametrize("name", list(CELLS))
def test_linear_field_gradient_reproduced_at_every_point(name, points):
    polygon = CELLS[name]
    geometry = single(name, points)
    G = np.array([[0.7, -1.3], [0.4, 1.1]])  # du/dX
    u = polygon @ G.T + np.array([0.3, -0.2])  # (6, 2) nodal values of u = a + G X
    grad = np.einsum("ia,qib->qab", u, geometry.dNdX[0])
    assert np.abs(grad - G).max() / np.abs(G).max() < 1e-12
    assert np.abs(geometry.dNdX[0].sum(axis=1)).max() < 1e-12


def test_uncorrected_gradients_are_plain_mvc():
    polygon = CELLS["arrow"]
    geometry = single("arrow", 3, correction=False)
    _, dN = mvc(polygon, geometry.points[0])
    np.testing.assert_allclose(geometry.dNdX[0], dN, rtol=0, atol=1e-12)


def test_correction_is_a_constant_shift_per_cell():
    raw, corrected = single("concave", 3, False), single("concave", 3, True)
    shift = corrected.dNdX[0] - raw.dNdX[0]  # (q, 6, 2)
    assert np.abs(shift - shift[0]).max() < 1e-13
    assert np.abs(shift).max() > 1e-3  # and it is not nothing on a concave cell


def test_jittered_mesh_all_properties():
    nodes, cells = jittered_honeycomb()
    polygons = nodes[cells]
    geometry = build_element_geometry(nodes, cells, 3)
    assert not geometry.bad_cells.any()
    areas = np.array([shoelace(p) for p in polygons])
    np.testing.assert_allclose(geometry.weights.sum(axis=1), areas, rtol=1e-13)
    assert divergence_errors(geometry, polygons).max() < 1e-13
    identity = np.einsum("cia,cqib->cqab", polygons - polygons.mean(axis=1, keepdims=True),
                         geometry.dNdX)
    assert np.abs(identity - np.eye(2)).max() < 1e-12


def test_translation_invariance():
    nodes, cells = jittered_honeycomb(4, 4)
    near = build_element_geometry(nodes, cells, 3)
    far = build_element_geometry(nodes + [1000.0, -2000.0], cells, 3)
    # Cells are processed relative to their vertex mean, so moving the mesh far
    # from the origin costs only the rounding of the input coordinates.
    np.testing.assert_allclose(far.weights, near.weights, rtol=1e-10)
    scale = np.abs(near.dNdX).max()
    assert np.abs(far.dNdX - near.dNdX).max() / scale < 1e-10
    np.testing.assert_allclose(far.points - [1000.0, -2000.0], near.points, atol=1e-10)


# --- bad cells ----------------------------------------------------------------


def _bad_cell_cases():
    hexagon = regular_hexagon()
    radii = np.tile([1.0, 0.8], 3)
    angles = np.deg2rad([0, 125, 240, 365, 485, 600])  # one cycle that winds twice
    return {
        "clockwise": hexagon[::-1],
        "repeated vertex": hexagon[[0, 1, 1, 3, 4, 5]],
        "not finite": np.where(np.arange(6)[:, None] == 2, np.nan, hexagon),
        "collinear": np.column_stack([np.arange(6.0), np.zeros(6)]),
        "crossing edges": hexagon[[0, 1, 3, 2, 4, 5]],
        "winds twice": np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]),
    }


@pytest.mark.parametrize("case", list(_bad_cell_cases()))
def test_bad_cell_flagged_without_exception(case):
    bad = _bad_cell_cases()[case]
    good = CELLS["concave"]
    nodes = np.vstack([good, bad])
    cells = np.array([range(6), range(6, 12)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from NaN or 0/0 either
        geometry = build_element_geometry(nodes, cells, 3)
    assert geometry.bad_cells.tolist() == [False, True]
    assert np.all(geometry.weights[1] == 0) and np.all(geometry.dNdX[1] == 0)
    assert np.isfinite(geometry.points).all()
    assert geometry.min_subtriangle_fraction[1] == 0 and not geometry.ear_clipped[1]
    # The good cell is unaffected by its bad neighbour.
    alone = single("concave", 3)
    np.testing.assert_array_equal(geometry.weights[0], alone.weights[0])
    np.testing.assert_array_equal(geometry.dNdX[0], alone.dNdX[0])


def test_clockwise_cell_reports_negative_area():
    geometry = build_element_geometry(regular_hexagon()[::-1], HEXAGON)
    assert geometry.bad_cells[0]
    assert geometry.area[0] == pytest.approx(-1.5 * math.sqrt(3), rel=1e-14)


# --- API ----------------------------------------------------------------------


def test_result_is_frozen_and_read_only():
    geometry = single("regular")
    assert isinstance(geometry, ElementGeometry)
    assert geometry.ncells == 1 and geometry.npoints == 18
    with pytest.raises(dataclasses.FrozenInstanceError):
        geometry.weights = None
    with pytest.raises(ValueError):
        geometry.dNdX[0, 0, 0, 0] = 1.0


@pytest.mark.parametrize("nodes, cells, points, message", [
    (np.zeros((6, 3)), HEXAGON, 3, "nodes"),
    (regular_hexagon(), [0, 1, 2, 3, 4, 5], 3, "cells"),
    (regular_hexagon(), [[0, 1, 2, 3, 4, 6]], 3, "outside"),
    (regular_hexagon(), [[0.0, 1, 2, 3, 4, 5]], 3, "integer"),
    (regular_hexagon(), HEXAGON, 4, "supported"),
])
def test_malformed_arguments_raise(nodes, cells, points, message):
    with pytest.raises(ValueError, match=message):
        build_element_geometry(nodes, cells, points)


def test_empty_mesh():
    geometry = build_element_geometry(np.zeros((0, 2)), np.zeros((0, 6), dtype=int))
    assert geometry.dNdX.shape == (0, 18, 6, 2) and geometry.bad_cells.shape == (0,)


# --- measurement ----------------------------------------------------------------


def test_measure_corrected_3_points_against_plain_25_points():
    # Not a timing test: how much the correction buys on a concave cell.
    polygon = CELLS["concave"]
    corrected_3 = divergence_errors(single("concave", 3, True), polygon[None])[0]
    plain_25 = divergence_errors(single("concave", 25, False), polygon[None])[0]
    print(f"\nconcave cell, divergence-consistency error: corrected 3 pts/triangle "
          f"{corrected_3:.2e}, uncorrected 25 pts/triangle {plain_25:.2e}")
    assert corrected_3 < 1e-12
    assert plain_25 > 1e-8
