"""Refinement below the honeycomb cell: quadratic triangles on the same smoothed geometry.

One mean-value-coordinate element per cell (the paper's discretisation) bends poorly
in members one or two cells wide: on real designs it is 15-44 % too stiff against a
converged continuum (docs/accuracy.md, "Against the continuum"). ``fidelity.subcell``
k >= 1 analyses the same smoothed cells with 6-node (quadratic, P2) triangles instead:

* level 1 cuts every cell into triangles, a fan from the Chebyshev centre of its
  kernel (the point :mod:`solver.geometry.elements` fans its quadrature from) or, for a
  cell that is not star-shaped or whose fan has a sliver, its max-min-area diagonal
  triangulation;
* every further level splits each triangle into four at its edge midpoints
  (6 * 4**(k - 1) triangles a hexagon);
* every triangle edge gets a midside node.

A P2 triangle's six nodes are stored in boundary order (corner, midside, corner, ...),
so a refined cell looks like a six-node polygon to everything downstream: the element
loop (6 nodes a cell), the boundary extraction of disc and self-contact (two straight
segments per quadratic edge), the crossing checks and the drawings. Cell sides stay
conforming because both cells that share a side split it at the same points.

A new node on a side between two nodes fixed in a direction is fixed in it (the
support clamps the whole side, as the linear side of the one-element cell does).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .elements import (
    FAN_GOOD_FRACTION,
    ElementGeometry,
    _kernel_centre,
    _perimeter,
    _triangle_areas,
    _triangulations,
)
from .quadrature import triangle_rule

#: Quadrature of a quadratic triangle: the 6-point degree-4 rule. The P2 gradients are
#: linear, so the linear stiffness (degree 2) is integrated exactly, and the neo-Hookean
#: integrand (rational in the gradient) to fourth order (Abaqus's
#: 6-node plane-strain triangle, with which the paper checked its designs, uses 3 points).
P2_POINTS = 6

#: Highest refinement level accepted (``fidelity.subcell``); level 3 has 96 triangles
#: and about 25 times the unknowns of level 0 per cell.
MAX_LEVEL = 3


def refine_continuum(continuum, level):
    """The continuum cut into quadratic triangles.

    Parameters
    ----------
    continuum : Continuum
        Cells of six nodes, counter-clockwise, all valid (not flagged bad).
    level : int
        1 .. :data:`MAX_LEVEL`.

    Returns
    -------
    Continuum
        ``cells`` of shape (t, 6) in the order (v0, m01, v1, m12, v2, m20); the
        original nodes keep their indices (so do the ports), new nodes follow; the
        new nodes' ``node_ids`` are -1 and every triangle's ``cell_ids`` entry is its
        parent cell's.
    """
    if not 1 <= level <= MAX_LEVEL:
        raise ValueError(f"subcell level must be 1..{MAX_LEVEL}, got {level}")
    triangles, parent, nodes, fixed, sides = _cell_triangles(continuum)
    for _ in range(level - 1):
        triangles, parent, nodes, fixed, sides = _split_in_four(triangles, parent, nodes, fixed, sides)
    mid, nodes, fixed, _ = _midpoints(triangles, nodes, fixed, sides)
    cells = np.stack([triangles[:, 0], mid[:, 0], triangles[:, 1], mid[:, 1], triangles[:, 2], mid[:, 2]], axis=1)
    node_ids = np.concatenate([continuum.node_ids, -np.ones(len(nodes) - len(continuum.nodes), dtype=np.int64)])
    return replace(continuum, cell_ids=continuum.cell_ids[parent], node_ids=node_ids, nodes=nodes,
                   cells=cells, fixed=fixed)


def _cell_triangles(continuum):
    """Level 1: a kernel fan or a diagonal triangulation per cell.

    Returns
    -------
    triangles : ndarray of int, shape (t, 3)
        Counter-clockwise corner nodes.
    parent : ndarray of int, shape (t,)
        The cell each triangle cuts.
    nodes, fixed : ndarray, shapes (p', 2)
        With the fan centres appended (free).
    sides : ndarray of int, shape (s,)
        Sorted keys (see :func:`_edge_keys`) of the cell sides.
    """
    nodes, cells, fixed = continuum.nodes, continuum.cells, continuum.fixed
    n = cells.shape[1]
    local = nodes[cells] - nodes[cells].mean(axis=1)[:, None, :]
    centre, _ = _kernel_centre(local, _perimeter(local))
    fan_xy = np.stack([np.broadcast_to(centre[:, None], local.shape), local, np.roll(local, -1, axis=1)], axis=2)
    area = 0.5 * np.abs(np.sum(local[..., 0] * np.roll(local[..., 1], -1, axis=1)
                               - np.roll(local[..., 0], -1, axis=1) * local[..., 1], axis=1))
    fans = _triangle_areas(fan_xy).min(axis=1) >= FAN_GOOD_FRACTION * area
    fan_cells = np.flatnonzero(fans)
    centre_ids = len(nodes) + np.arange(len(fan_cells))
    ring = cells[fan_cells]
    fan = np.stack([np.repeat(centre_ids, n), ring.ravel(), np.roll(ring, -1, axis=1).ravel()], axis=1)
    other = np.flatnonzero(~fans)
    diagonal = _diagonal_triangles(nodes, cells[other])
    triangles = np.concatenate([fan, diagonal.reshape(-1, 3)])
    parent = np.concatenate([np.repeat(fan_cells, n), np.repeat(other, n - 2)])
    order = np.argsort(parent, kind="stable")  # triangles of a cell together, cells in order
    centres = nodes[cells[fan_cells]].mean(axis=1) + centre[fan_cells]
    nodes = np.concatenate([nodes, centres])
    fixed = np.concatenate([fixed, np.zeros((len(fan_cells), 2), dtype=bool)])
    sides = np.unique(_edge_keys(cells, np.roll(cells, -1, axis=1), len(nodes)))
    return triangles[order], parent[order], nodes, fixed, sides


def _diagonal_triangles(nodes, cells):
    """Max-min-area diagonal triangulation of cells (m, n): node triples (m, n - 2, 3)."""
    if len(cells) == 0:
        return np.zeros((0, cells.shape[1] - 2, 3), dtype=np.int64)
    choices = _triangulations(cells.shape[1])  # (k, n - 2, 3) local indices
    smallest = _triangle_areas(nodes[cells][:, choices]).min(axis=2)  # (m, k)
    pick = choices[np.argmax(smallest, axis=1)]  # (m, n - 2, 3)
    return np.take_along_axis(cells[:, None, :], pick.reshape(len(cells), -1)[:, None, :], axis=2).reshape(pick.shape)


def _edge_keys(a, b, p):
    """Order-independent integer keys of edges (a, b) over p nodes."""
    a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
    return np.minimum(a, b) * p + np.maximum(a, b)


def _midpoints(triangles, nodes, fixed, sides):
    """A node at the midpoint of every triangle edge.

    Returns
    -------
    mid : ndarray of int, shape (t, 3)
        The midpoint node of edges (v0 v1), (v1 v2), (v2 v0).
    nodes, fixed : ndarray
        With the midpoints appended; a midpoint of a cell side is fixed in a direction
        where both ends are.
    sides : ndarray of int
        Sorted keys of the cell sides' halves, over the new node count.
    """
    p = len(nodes)
    a, b = triangles, np.roll(triangles, -1, axis=1)
    keys, inverse = np.unique(_edge_keys(a, b, p), return_inverse=True)
    lo, hi = keys // p, keys % p
    mid_ids = p + np.arange(len(keys))
    on_side = np.isin(keys, sides)
    new_fixed = fixed[lo] & fixed[hi] & on_side[:, None]
    q = p + len(keys)
    halves = np.concatenate([_edge_keys(lo[on_side], mid_ids[on_side], q),
                             _edge_keys(mid_ids[on_side], hi[on_side], q)])
    nodes = np.concatenate([nodes, 0.5 * (nodes[lo] + nodes[hi])])
    return mid_ids[inverse.reshape(triangles.shape)], nodes, np.concatenate([fixed, new_fixed]), np.sort(halves)


def _split_in_four(triangles, parent, nodes, fixed, sides):
    """Split every triangle into four at its edge midpoints (same orientation)."""
    mid, nodes, fixed, sides = _midpoints(triangles, nodes, fixed, sides)
    v0, v1, v2 = triangles.T
    m01, m12, m20 = mid.T
    children = np.stack([
        np.stack([v0, m01, m20], axis=1), np.stack([m01, v1, m12], axis=1),
        np.stack([m20, m12, v2], axis=1), np.stack([m01, m12, m20], axis=1),
    ], axis=1).reshape(-1, 3)
    return children, np.repeat(parent, 4), nodes, fixed, sides


def p2_element_geometry(nodes, cells, points_per_triangle=P2_POINTS):
    """Quadrature and reference gradients of straight-sided 6-node triangles.

    Parameters
    ----------
    nodes : ndarray, shape (p, 2)
        Reference positions (mm).
    cells : ndarray of int, shape (t, 6)
        (v0, m01, v1, m12, v2, m20), counter-clockwise, midside nodes at the edge
        midpoints (as :func:`refine_continuum` makes them).
    points_per_triangle : int
        A rule of :func:`solver.geometry.quadrature.triangle_rule`.

    Returns
    -------
    ElementGeometry
        q = ``points_per_triangle`` points a cell; triangles of non-positive area are
        flagged in ``bad_cells`` with zero weights and gradients.
    """
    bary, rule_weights = triangle_rule(points_per_triangle)
    corners = nodes[cells[:, 0::2]]  # (t, 3, 2)
    edge1, edge2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * (edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0])
    bad = ~(area > 1e-14 * np.sum(edge1**2 + edge2**2, axis=1))
    safe = np.where(bad, 1.0, area)
    # dL_i/dX of the barycentric coordinates: rows of the inverse of [[1,1,1],[x],[y]].
    x, y = corners[..., 0], corners[..., 1]
    grad_l = np.stack([np.roll(y, -1, axis=1) - np.roll(y, 1, axis=1),
                       np.roll(x, 1, axis=1) - np.roll(x, -1, axis=1)], axis=-1) / (2.0 * safe)[:, None, None]
    dNdL = _p2_shape_derivatives(bary)  # (k, 6, 3)
    dNdX = np.einsum("knl,tld->tknd", dNdL, grad_l)
    weights = np.where(bad, 0.0, area)[:, None] * rule_weights[None, :]
    dNdX[bad] = 0.0
    points = np.einsum("kl,tld->tkd", bary, corners)
    ones = np.ones(len(cells))
    arrays = [dNdX, weights, area, points, np.zeros(len(cells), dtype=bool), np.where(bad, 0.0, ones), bad]
    for array in arrays:
        array.setflags(write=False)
    return ElementGeometry(*arrays)


def _p2_shape_derivatives(bary):
    """dN_a/dL_l of the six P2 shape functions at barycentric points (k, 3): (k, 6, 3).

    Node order (v0, m01, v1, m12, v2, m20); N_vi = L_i (2 L_i - 1), N_mij = 4 L_i L_j.
    """
    k = len(bary)
    d = np.zeros((k, 6, 3))
    for corner, node in enumerate((0, 2, 4)):
        d[:, node, corner] = 4.0 * bary[:, corner] - 1.0
    for (i, j), node in zip(((0, 1), (1, 2), (2, 0)), (1, 3, 5)):
        d[:, node, i] = 4.0 * bary[:, j]
        d[:, node, j] = 4.0 * bary[:, i]
    return d

