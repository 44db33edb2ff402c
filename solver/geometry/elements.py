"""Per-mesh precomputation for the total-Lagrangian MVC elements.

For every cell of the reference (smoothed, undeformed) mesh this module builds
the quadrature points and weights and the reference gradients dN/dX of the mean
value shape functions at those points, once per design.

Sub-triangulation. Each cell is cut into n triangles (n = vertices per cell):

* a fan (c, v_i, v_{i+1}) from the Chebyshev centre c of the cell's kernel,
  the point that maximises the smallest signed distance to the edge lines. Any
  point with positive depth sees every edge from the inside, so every fan
  triangle is positive even for concave (star-shaped) cells, where the vertex
  mean may lie outside the kernel;
* if the kernel is empty (the cell is not star-shaped) or the fan has a sliver,
  the best of the cell's diagonal triangulations (the max-min-area one among
  all n - 2 triangle triangulations; ear clipping yields one of these), with its
  two largest triangles halved so that every cell still has n triangles and
  the arrays stay rectangular.

Gradient correction. MVC gradients are not polynomial, so fan quadrature
violates the discrete divergence theorem on concave cells and the patch test
fails (``solver-techniques.md`` §4). The correction of Talischi & Paulino adds a
constant per shape function and cell,

    dN_i(x_q) += (oint N_i n ds - sum_q dN_i(x_q) w_q) / |E|,

which makes sum_q dN_i w_q equal to the exact boundary integral while keeping
sum_i X_i (x) dN_i = I and sum_i dN_i = 0 at every point.

Bad cells never raise: they are flagged in :attr:`ElementGeometry.bad_cells`
and get zero weights and gradients, and the caller decides what to do.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numba
import numpy as np

from .mvc import mvc_batch
from .quadrature import triangle_rule

#: A fan whose smallest triangle is at least this fraction of the cell area is
#: used as is; below it the diagonal triangulations are tried as well and the
#: one with the larger smallest triangle wins.
FAN_GOOD_FRACTION = 0.02

#: A cell whose best sub-triangulation still has a triangle below this fraction
#: of the cell area is numerically degenerate and flagged bad.
BAD_FRACTION = 1e-12

# Relative tolerances, scaled by the cell perimeter (mm) or its square (mm^2).
_EDGE_TOL = 1e-9  # shortest admissible edge / perimeter
_AREA_TOL = 1e-12  # smallest admissible area / perimeter^2
_DEPTH_TOL = 1e-9  # slack allowed on the kernel constraints / perimeter
_ORIENT_TOL = 1e-12  # orientation tests in the simplicity check / perimeter^2


@dataclass(frozen=True)
class ElementGeometry:
    """Quadrature data of a mesh in its reference configuration.

    With c cells of n vertices, t = n sub-triangles per cell and k points per
    triangle, a cell has q = n * k quadrature points, ordered triangle by
    triangle.

    Attributes
    ----------
    dNdX : ndarray, shape (c, q, n, 2)
        Reference gradients of the shape functions at the quadrature points
        (1/mm), gradient-corrected if requested. Zero for bad cells.
    weights : ndarray, shape (c, q)
        Quadrature weights, i.e. the area measure (mm^2), without thickness. They
        sum to the cell area. Zero for bad cells.
    area : ndarray, shape (c,)
        Exact signed polygon (shoelace) areas (mm^2); non-positive for inverted
        cells.
    points : ndarray, shape (c, q, 2)
        Quadrature point positions (mm). For bad cells, the vertex mean (0 when
        a vertex is not finite), repeated.
    ear_clipped : ndarray of bool, shape (c,)
        The cell was cut by a diagonal (ear-clipping) triangulation instead of
        a fan.
    min_subtriangle_fraction : ndarray, shape (c,)
        Smallest sub-triangle area over the cell area (-); 0 for bad cells. A
        regular hexagon gives 1/6.
    bad_cells : ndarray of bool, shape (c,)
        Cells that cannot be integrated: not finite, non-positive area (e.g.
        clockwise/inverted), a degenerate edge, self-intersecting, or no
        sub-triangulation with all triangles positive.
    """

    dNdX: np.ndarray
    weights: np.ndarray
    area: np.ndarray
    points: np.ndarray
    ear_clipped: np.ndarray
    min_subtriangle_fraction: np.ndarray
    bad_cells: np.ndarray

    @property
    def ncells(self):
        """Number of cells c."""
        return self.weights.shape[0]

    @property
    def npoints(self):
        """Quadrature points per cell q."""
        return self.weights.shape[1]


def regular_hexagon(radius=1.0, center=(0.0, 0.0)):
    """Vertices of a pointy-top regular hexagon, in the mesh's cell order.

    Parameters
    ----------
    radius : float
        Circumradius = edge length (mm).
    center : array_like, shape (2,)
        Centre (mm).

    Returns
    -------
    ndarray, shape (6, 2)
        Counter-clockwise vertices starting at the upper-right one:
        [UR, top, UL, LL, bottom, LR] (mm).

    Examples
    --------
    >>> np.round(regular_hexagon(), 3)[:2].tolist()
    [[0.866, 0.5], [0.0, 1.0]]
    """
    angles = np.deg2rad(30.0 + 60.0 * np.arange(6))
    offsets = np.column_stack([np.cos(angles), np.sin(angles)])
    return np.asarray(center, dtype=float) + radius * offsets


def boundary_shape_integrals(vertices):
    """Exact boundary integrals oint_dE N_i n ds of shape functions on polygons.

    N_i is linear along each edge, 1 at vertex i and 0 at the other vertices,
    so only the two edges at vertex i contribute, each with half its length
    times its outward normal.

    Parameters
    ----------
    vertices : ndarray, shape (c, n, 2)
        Counter-clockwise polygon vertices (mm).

    Returns
    -------
    ndarray, shape (c, n, 2)
        The integrals (mm). Their sum over i is 0, and
        sum_i X_i (x) result_i = area * I.
    """
    # (L n) of edge (a -> b) for CCW order is (b - a) rotated clockwise; the two
    # edges at vertex i add up to half of v_{i+1} - v_{i-1}, rotated.
    chord = np.roll(vertices, -1, axis=-2) - np.roll(vertices, 1, axis=-2)
    return 0.5 * np.stack([chord[..., 1], -chord[..., 0]], axis=-1)


def build_element_geometry(nodes, cells, points_per_triangle=3, gradient_correction=True):
    """Sub-triangulate the cells and evaluate quadrature and MVC gradients.

    Parameters
    ----------
    nodes : array_like, shape (p, 2)
        Reference node coordinates (mm).
    cells : array_like of int, shape (c, n)
        Node indices of each cell, counter-clockwise; n >= 3 (6 for honeycombs).
    points_per_triangle : int
        Triangle rule per sub-triangle, one of
        :data:`solver.geometry.quadrature.SUPPORTED_RULES`.
    gradient_correction : bool
        Apply the divergence-consistency correction to dN/dX.

    Returns
    -------
    ElementGeometry
        Bad cells are flagged in ``bad_cells``, never raised.

    Raises
    ------
    ValueError
        Only for malformed arguments: wrong shapes, node indices out of range or
        an unsupported ``points_per_triangle``.
    """
    bary, rule_weights = triangle_rule(points_per_triangle)
    nodes, cells = _checked_mesh(nodes, cells)
    vertices = nodes[cells]  # (c, n, 2)
    # Work relative to each cell's vertex mean: areas and orientation tests then
    # lose no digits to the cells' distance from the origin.
    origin = vertices.mean(axis=1)  # (c, 2)
    local = vertices - origin[:, None, :]
    with np.errstate(invalid="ignore", over="ignore"):
        area, bad = _cell_validity(local)
    # Bad cells are swapped for a regular polygon so that every later step runs
    # on finite, valid data without masking; their results are zeroed at the end.
    stand_in = _regular_polygon(cells.shape[1])
    safe = np.where(bad[:, None, None], stand_in, local)
    triangles, ear_clipped, fraction = _sub_triangulation(safe)
    late = ~(fraction > BAD_FRACTION)  # no valid sub-triangulation; NaN included
    if late.any():
        # Their triangles may reach outside the cell, where MVC is undefined.
        safe[late] = stand_in
        triangles[late] = _sub_triangulation(safe[late])[0]
        bad |= late
    points, weights = _quadrature(triangles, bary, rule_weights)  # local coordinates
    _, dNdX = mvc_batch(safe, points)
    if gradient_correction:
        dNdX = _corrected(dNdX, weights, boundary_shape_integrals(safe))
    return _finalised(dNdX, weights, area, points, origin, ear_clipped, fraction, bad)


def _checked_mesh(nodes, cells):
    nodes = np.asarray(nodes, dtype=float)
    cells = np.asarray(cells)
    if nodes.ndim != 2 or nodes.shape[1] != 2:
        raise ValueError(f"nodes must have shape (p, 2), got {nodes.shape}")
    if cells.ndim != 2 or cells.shape[1] < 3:
        raise ValueError(f"cells must have shape (c, n) with n >= 3, got {cells.shape}")
    if cells.size and not np.issubdtype(cells.dtype, np.integer):
        raise ValueError(f"cells must hold integer node indices, got dtype {cells.dtype}")
    if cells.size and (cells.min() < 0 or cells.max() >= len(nodes)):
        raise ValueError(f"cells refer to nodes outside 0..{len(nodes) - 1}")
    return nodes, cells.astype(np.intp, copy=False)


def _regular_polygon(n):
    """Unit regular n-gon, CCW, shape (n, 2): a harmless stand-in for bad cells."""
    angles = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([np.cos(angles), np.sin(angles)])


def _signed_area(vertices):
    """Shoelace areas of polygons (..., n, 2) -> (...,), positive for CCW (mm^2)."""
    x, y = vertices[..., 0], vertices[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _perimeter(local):
    """Perimeters of polygons (c, n, 2) -> (c,) (mm)."""
    edges = np.roll(local, -1, axis=1) - local
    return np.hypot(edges[..., 0], edges[..., 1]).sum(axis=1)


def _cell_validity(local):
    """Signed areas (c,) and a first bad flag (c,) of cells (c, n, 2).

    Checks what every later step relies on: finite vertices, positive area and
    no degenerate edge. Simplicity is established later, more cheaply, by the
    fan itself (:func:`_sub_triangulation`).
    """
    edges = np.roll(local, -1, axis=1) - local  # (c, n, 2)
    lengths = np.hypot(edges[..., 0], edges[..., 1])
    perimeter = lengths.sum(axis=1)
    area = _signed_area(local)
    good = np.isfinite(perimeter) & np.isfinite(area) & (perimeter > 0)
    good &= area > _AREA_TOL * perimeter**2
    good &= lengths.min(axis=1) > _EDGE_TOL * perimeter
    return area, ~good


def _is_simple(local):
    """True where no two edges of a polygon (c, n, 2) cross or touch."""
    n = local.shape[1]
    edges = np.roll(local, -1, axis=1) - local  # (c, n, 2)
    tol = _ORIENT_TOL * _perimeter(local) ** 2
    # Adjacent edges meet at their shared vertex only, unless the polygon folds
    # back on itself there (a zero-angle spike).
    turn = _cross(np.roll(edges, 1, axis=1), edges)
    back = np.sum(np.roll(edges, 1, axis=1) * edges, axis=-1) < 0
    simple = ~np.any((np.abs(turn) <= tol[:, None]) & back, axis=1)
    pairs = [(i, j) for i in range(n) for j in range(i + 2, n) if (j + 1) % n != i]
    if not pairs:
        return simple
    i, j = np.array(pairs).T
    a, b = local[:, i], local[:, (i + 1) % n]  # (c, m, 2) edge i
    p, r = local[:, j], local[:, (j + 1) % n]  # edge j
    d1, d2 = _cross(b - a, p - a), _cross(b - a, r - a)
    d3, d4 = _cross(r - p, a - p), _cross(r - p, b - p)
    tol = tol[:, None]
    # Closed segments intersect iff each straddles (or touches) the other's
    # line; the collinear case (all four ~0) needs an overlap test instead.
    straddle = (d1 * d2 <= tol**2) & (d3 * d4 <= tol**2)
    collinear = (np.abs(d1) <= tol) & (np.abs(d2) <= tol)
    direction = b - a
    s_p, s_r = np.sum((p - a) * direction, -1), np.sum((r - a) * direction, -1)
    span = np.sum(direction * direction, -1)
    overlap = (np.maximum(s_p, s_r) >= 0) & (np.minimum(s_p, s_r) <= span)
    hits = np.where(collinear, overlap, straddle)
    return simple & ~np.any(hits, axis=1)


def _kernel_centre(local, perimeter):
    """Chebyshev centre of each polygon's kernel, by vertex enumeration.

    Compiled twin of :func:`_kernel_centre_numpy`, which documents the method;
    same arguments and results.
    """
    local = np.ascontiguousarray(local, dtype=np.float64)
    perimeter = np.ascontiguousarray(perimeter, dtype=np.float64)
    centre = np.empty((local.shape[0], 2))
    depth = np.empty(local.shape[0])
    _kernel_centre_kernel(local, perimeter, centre, depth)
    return centre, depth


def _kernel_centre_numpy(local, perimeter):
    """Chebyshev centre of each polygon's kernel, by vertex enumeration.

    Maximises t subject to m_e . (x - v_e) >= t for every edge e, with m_e the
    inward unit normal: a linear program in (x, y, t) whose optimum is a vertex
    where three constraints are active. With six edges there are only 20
    triples, so solving all of them at once beats an LP solver by orders of
    magnitude.

    Parameters
    ----------
    local : ndarray, shape (c, n, 2)
        Valid CCW polygons (mm).
    perimeter : ndarray, shape (c,)
        Their perimeters (mm), for tolerances.

    Returns
    -------
    centre : ndarray, shape (c, 2)
        The centre (mm); ties (a segment of optima) are averaged.
    depth : ndarray, shape (c,)
        Its distance to the nearest edge line (mm); <= 0 if the kernel is empty.
    """
    n = local.shape[1]
    edges = np.roll(local, -1, axis=1) - local
    length = np.hypot(edges[..., 0], edges[..., 1])
    mx, my = -edges[..., 1] / length, edges[..., 0] / length  # (c, n) inward normal
    offset = mx * local[..., 0] + my * local[..., 1]  # (c, n): m_e . x >= offset_e + t
    i, j, k = _edge_triples(n)
    # Subtracting the active rows pairwise eliminates t: a 2x2 system for x.
    ax, ay, fa = mx[:, i] - mx[:, j], my[:, i] - my[:, j], offset[:, i] - offset[:, j]
    bx, by, fb = mx[:, i] - mx[:, k], my[:, i] - my[:, k], offset[:, i] - offset[:, k]
    det = ax * by - ay * bx  # (c, m); 0 only if two normals coincide (parallel edges)
    regular = np.abs(det) > 1e-12
    det = np.where(regular, det, 1.0)
    x = (fa * by - fb * ay) / det
    y = (ax * fb - bx * fa) / det
    t = mx[:, i] * x + my[:, i] * y - offset[:, i]  # (c, m)
    slack = (x[..., None] * mx[:, None, :] + y[..., None] * my[:, None, :]
             - offset[:, None, :] - t[..., None])  # (c, m, n)
    tol = (_DEPTH_TOL * perimeter)[:, None]
    feasible = regular & np.all(slack >= -tol[..., None], axis=-1)
    t = np.where(feasible, t, -np.inf)
    depth = t.max(axis=1)
    best = feasible & (t >= depth[:, None] - tol)
    count = best.sum(axis=1)
    # An empty kernel leaves no candidate: fall back to the vertex mean (the
    # local origin), whose fan then has a negative triangle and is rejected.
    centre = np.stack([np.sum(x * best, axis=1), np.sum(y * best, axis=1)], axis=-1)
    return centre / np.maximum(count, 1)[:, None], depth


@numba.njit(cache=True, nogil=True)
def _kernel_centre_kernel(local, perimeter, centre, depth):  # pragma: no cover - compiled
    """Loop form of _kernel_centre_numpy, filling centre (c, 2) and depth (c,)."""
    c, n = local.shape[0], local.shape[1]
    mx, my, offset = np.empty(n), np.empty(n), np.empty(n)
    m = n * (n - 1) * (n - 2) // 6
    cand_x, cand_y, cand_t = np.empty(m), np.empty(m), np.empty(m)
    for e in range(c):
        for a in range(n):
            b = (a + 1) % n
            ex = local[e, b, 0] - local[e, a, 0]
            ey = local[e, b, 1] - local[e, a, 1]
            length = np.hypot(ex, ey)
            mx[a], my[a] = -ey / length, ex / length
            offset[a] = mx[a] * local[e, a, 0] + my[a] * local[e, a, 1]
        tol = _DEPTH_TOL * perimeter[e]
        best = -np.inf
        idx = 0
        for i in range(n):
            for j in range(i + 1, n):
                for k in range(j + 1, n):
                    cand_t[idx] = -np.inf  # infeasible unless proven otherwise
                    ax, ay, fa = mx[i] - mx[j], my[i] - my[j], offset[i] - offset[j]
                    bx, by, fb = mx[i] - mx[k], my[i] - my[k], offset[i] - offset[k]
                    det = ax * by - ay * bx
                    if abs(det) > 1e-12:
                        x = (fa * by - fb * ay) / det
                        y = (ax * fb - bx * fa) / det
                        t = mx[i] * x + my[i] * y - offset[i]
                        feasible = True
                        for a in range(n):
                            if mx[a] * x + my[a] * y - offset[a] - t < -tol:
                                feasible = False
                                break
                        if feasible:
                            cand_x[idx], cand_y[idx], cand_t[idx] = x, y, t
                            best = max(best, t)
                    idx += 1
        sx, sy, count = 0.0, 0.0, 0
        for idx in range(m):
            if cand_t[idx] > -np.inf and cand_t[idx] >= best - tol:
                sx += cand_x[idx]
                sy += cand_y[idx]
                count += 1
        count = max(count, 1)
        centre[e, 0], centre[e, 1] = sx / count, sy / count
        depth[e] = best


@functools.lru_cache(maxsize=None)
def _edge_triples(n):
    """Index arrays (i, j, k) of all C(n, 3) edge triples, i < j < k."""
    return tuple(np.array(list(itertools.combinations(range(n), 3)), dtype=np.intp).T)


def _fan(local, centre):
    """Fan triangles (c, v_i, v_{i+1}) of polygons (c, n, 2) -> (c, n, 3, 2)."""
    apex = np.broadcast_to(centre[:, None, :], local.shape)
    return np.stack([apex, local, np.roll(local, -1, axis=1)], axis=2)


def _triangle_areas(triangles):
    """Signed areas of triangles (..., 3, 2) -> (...,) (mm^2)."""
    return 0.5 * _cross(triangles[..., 1, :] - triangles[..., 0, :],
                        triangles[..., 2, :] - triangles[..., 0, :])


@functools.lru_cache(maxsize=None)
def _triangulations(n):
    """All diagonal triangulations of a convex n-gon's index cycle.

    Returns
    -------
    ndarray of int, shape (Catalan(n - 2), n - 2, 3)
        Vertex triples, each in increasing (hence CCW) order.
    """

    def chain(lo, hi):
        if hi - lo < 2:
            return [[]]
        return [[(lo, mid, hi)] + left + right
                for mid in range(lo + 1, hi)
                for left in chain(lo, mid) for right in chain(mid, hi)]

    return np.array(chain(0, n - 1), dtype=np.intp)


def _best_triangulation(local):
    """Max-min-area diagonal triangulation of polygons (m, n, 2).

    A triangulation whose triangles are all positively oriented covers the
    polygon exactly once (its triangles' areas add up to the polygon's, and the
    winding number is 1 inside, 0 outside), so no diagonal-inside test is
    needed.

    Returns
    -------
    ndarray, shape (m, n - 2, 3, 2)
        Triangles (mm).
    """
    choices = _triangulations(local.shape[1])  # (k, n - 2, 3)
    candidates = local[:, choices]  # (m, k, n - 2, 3, 2)
    smallest = _triangle_areas(candidates).min(axis=2)  # (m, k)
    pick = np.argmax(smallest, axis=1)
    return candidates[np.arange(len(local)), pick]


def _split_largest(triangles, count):
    """Halve the ``count`` largest triangles at their longest edge's midpoint.

    Parameters
    ----------
    triangles : ndarray, shape (m, t, 3, 2)
        CCW triangles (mm), t >= count.
    count : int
        How many to split.

    Returns
    -------
    ndarray, shape (m, t + count, 3, 2)
        The untouched triangles followed by the halves, all CCW.
    """
    m, t = triangles.shape[:2]
    order = np.argsort(_triangle_areas(triangles), axis=1)
    rows = np.arange(m)[:, None]
    keep = triangles[rows, order[:, : t - count]]
    split = triangles[rows, order[:, t - count:]]  # (m, count, 3, 2)
    sides = np.roll(split, -1, axis=2) - split  # side s runs from vertex s to s+1
    longest = np.argmax(np.sum(sides**2, axis=-1), axis=2)  # (m, count)
    # Rotate each triangle so that its longest side is (p0, p1), then cut it
    # from the midpoint of that side to the opposite vertex p2.
    rotate = (longest[..., None] + np.arange(3)) % 3  # (m, count, 3)
    p = np.take_along_axis(split, rotate[..., None], axis=2)
    mid = 0.5 * (p[:, :, 0] + p[:, :, 1])
    first = np.stack([p[:, :, 0], mid, p[:, :, 2]], axis=2)
    second = np.stack([mid, p[:, :, 1], p[:, :, 2]], axis=2)
    return np.concatenate([keep, first, second], axis=1)


def _sub_triangulation(local):
    """n positive sub-triangles per cell: a kernel fan, else a diagonal split.

    Parameters
    ----------
    local : ndarray, shape (c, n, 2)
        Cells with finite vertices, positive area and no degenerate edge (mm).

    Returns
    -------
    triangles : ndarray, shape (c, n, 3, 2)
        CCW sub-triangles (mm).
    ear_clipped : ndarray of bool, shape (c,)
    fraction : ndarray, shape (c,)
        Smallest triangle area over the cell area; NaN or <= 0 where the cell
        admits no valid sub-triangulation (not simple, or degenerate).
    """
    area = _signed_area(local)
    centre, _ = _kernel_centre(local, _perimeter(local))
    triangles = _fan(local, centre)
    fraction = _triangle_areas(triangles).min(axis=1) / area
    # A fan of positive triangles whose angles at the centre add up to one turn
    # proves the cell simple and star-shaped (each ray from the centre meets
    # the boundary once); more turns mean a self-overlapping cell.
    spokes = triangles[:, :, 1:] - triangles[:, :, :1]  # (c, n, 2, 2)
    turn = np.arctan2(_cross(spokes[:, :, 0], spokes[:, :, 1]),
                      np.sum(spokes[:, :, 0] * spokes[:, :, 1], axis=-1)).sum(axis=1)
    fraction[turn > 3.0 * np.pi] = np.nan
    ear_clipped = np.zeros(len(local), dtype=bool)
    poor = np.flatnonzero(~(fraction >= FAN_GOOD_FRACTION))  # also NaN
    if local.shape[1] < 4 or len(poor) == 0:
        return triangles, ear_clipped, fraction
    clipped = _split_largest(_best_triangulation(local[poor]), 2)  # (m, n, 3, 2)
    clipped_fraction = _triangle_areas(clipped).min(axis=1) / area[poor]
    better = ~(clipped_fraction <= fraction[poor])  # a NaN fan loses
    take = poor[better]
    triangles[take] = clipped[better]
    fraction[take] = clipped_fraction[better]
    ear_clipped[take] = True
    # The positivity argument for diagonal triangulations needs a simple
    # boundary; only these few cells pay for the pairwise edge test.
    fraction[poor[~_is_simple(local[poor])]] = np.nan
    return triangles, ear_clipped, fraction


def _quadrature(triangles, bary, rule_weights):
    """Map a triangle rule onto sub-triangles (c, t, 3, 2).

    Returns
    -------
    points : ndarray, shape (c, t * k, 2)
    weights : ndarray, shape (c, t * k)
        Area measure (mm^2).
    """
    c, t = triangles.shape[:2]
    q = t * len(rule_weights)
    points = bary @ triangles  # (k, 3) @ (c, t, 3, 2) -> (c, t, k, 2)
    weights = _triangle_areas(triangles)[..., None] * rule_weights  # (c, t, k)
    return points.reshape(c, q, 2), weights.reshape(c, q)


def _corrected(dNdX, weights, boundary):
    """Divergence-consistent gradients (c, q, n, 2), updating ``dNdX`` in place.

    Dividing by the quadrature area sum_q w_q (equal to |E| up to round-off)
    makes sum_q dN_i w_q reproduce ``boundary`` (c, n, 2) to round-off.
    """
    c, q, n, _ = dNdX.shape
    integrated = (weights[:, None, :] @ dNdX.reshape(c, q, 2 * n)).reshape(c, n, 2)
    measure = weights.sum(axis=1)
    dNdX += ((boundary - integrated) / measure[:, None, None])[:, None]
    return dNdX


def _finalised(dNdX, weights, area, points, origin, ear_clipped, fraction, bad):
    """Zero bad cells, move points back to global coordinates, freeze arrays.

    The arrays are this module's own temporaries, so they are edited in place.
    """
    # Bad cells were computed on a stand-in polygon: overwrite, do not mask.
    dNdX[bad] = 0.0
    weights[bad] = 0.0
    anchor = np.where(np.isfinite(origin), origin, 0.0)[:, None, :]
    points += anchor
    points[bad] = anchor[bad]
    fraction[bad] = 0.0
    ear_clipped[bad] = False
    arrays = [dNdX, weights, area, points, ear_clipped, fraction, bad]
    for array in arrays:
        array.setflags(write=False)
    return ElementGeometry(*arrays)
