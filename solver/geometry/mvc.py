"""Mean value coordinates (MVC) and their gradients on simple polygons.

Floater's mean value coordinates, in the signed form of Hormann & Floater
(2006) that stays valid for concave polygons: the half-angle tangents are
signed, so vertices seen "from behind" a reflex vertex get negative weights
while the coordinates still sum to one and reproduce linear fields exactly.
The formulas are those of ``paper-notes.md`` §4.2.

For a point x and vertices v_i (cyclic indices):

* s_i = v_i - x, r_i = |s_i|, A_i = det(s_i, s_{i+1}), D_i = s_i . s_{i+1};
* t_i = tan(alpha_i / 2) = A_i / (r_i r_{i+1} + D_i) = (r_i r_{i+1} - D_i) / A_i,
  alpha_i the signed angle subtended by edge (v_i, v_{i+1}); the form without
  cancellation is used (the second one when D_i < 0, i.e. near an edge);
* w_i = (t_{i-1} + t_i) / r_i and N_i = w_i / sum_j w_j.

The gradients follow by the quotient rule. They are with respect to the
evaluation point, i.e. reference-configuration gradients dN/dX (1/mm) when the
polygon is an undeformed cell in mm.

Round-off grows like eps * (cell size) / (distance to the boundary) and like
eps * (distance to the origin) / (cell size): pass coordinates relative to a
point near the polygon (as :mod:`solver.geometry.elements` does) for full accuracy.

:func:`mvc_batch` is a compiled (numba) kernel; :func:`mvc_batch_numpy` is its
vectorised NumPy twin, kept as the readable reference and compared with it in
the tests.
"""

from __future__ import annotations

import numba
import numpy as np


def mvc(polygon, points):
    """Mean value coordinates and their gradients at points inside one polygon.

    Parameters
    ----------
    polygon : array_like, shape (n, 2)
        Vertices of a simple polygon (mm), counter-clockwise, n >= 3. It may be
        concave. (Clockwise input gives the same coordinates.)
    points : array_like, shape (q, 2)
        Evaluation points (mm), strictly inside the polygon. Points on the
        boundary give non-finite values; they are not checked for.

    Returns
    -------
    N : ndarray, shape (q, n)
        N[k, i] is the coordinate of vertex i at point k (-); rows sum to 1.
    dN : ndarray, shape (q, n, 2)
        dN[k, i] is the gradient of N_i at point k (1/mm).

    Examples
    --------
    >>> square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> N, dN = mvc(square, [[0.5, 0.5]])
    >>> np.round(N, 12).tolist()
    [[0.25, 0.25, 0.25, 0.25]]
    """
    polygon = np.asarray(polygon, dtype=float)
    points = np.asarray(points, dtype=float)
    if polygon.ndim != 2 or polygon.shape[1] != 2 or polygon.shape[0] < 3:
        raise ValueError(f"polygon must have shape (n, 2) with n >= 3, got {polygon.shape}")
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must have shape (q, 2), got {points.shape}")
    N, dN = mvc_batch(polygon[None], points[None])
    return N[0], dN[0]


def mvc_batch(polygons, points):
    """Mean value coordinates for many polygons at once (no input checks).

    Compiled twin of :func:`mvc_batch_numpy` (same formulas, same results to
    round-off, 10 to 25 times faster); the first call in a fresh checkout
    compiles it (cached on disk afterwards).

    Parameters
    ----------
    polygons : ndarray, shape (c, n, 2)
        c simple polygons with n vertices each (mm).
    points : ndarray, shape (c, q, 2)
        q evaluation points strictly inside each polygon (mm).

    Returns
    -------
    N : ndarray, shape (c, q, n)
        Coordinates (-).
    dN : ndarray, shape (c, q, n, 2)
        Gradients with respect to the evaluation point (1/mm).
    """
    polygons = np.ascontiguousarray(polygons, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    c, q, n = points.shape[0], points.shape[1], polygons.shape[1]
    N = np.empty((c, q, n))
    dN = np.empty((c, q, n, 2))
    _mvc_kernel(polygons, points, N, dN)
    return N, dN


def mvc_batch_numpy(polygons, points):
    """Pure-NumPy reference implementation of :func:`mvc_batch`.

    Parameters
    ----------
    polygons : ndarray, shape (c, n, 2)
        c simple polygons with n vertices each (mm).
    points : ndarray, shape (c, q, 2)
        q evaluation points strictly inside each polygon (mm).

    Returns
    -------
    N : ndarray, shape (c, q, n)
        Coordinates (-).
    dN : ndarray, shape (c, q, n, 2)
        Gradients with respect to the evaluation point (1/mm).
    """
    s = polygons[:, None, :, :] - points[:, :, None, :]  # (c, q, n, 2) v_i - x
    r = np.sqrt(s[..., 0] ** 2 + s[..., 1] ** 2)  # (c, q, n)
    s_next = np.roll(s, -1, axis=2)  # s_{i+1}
    r_next = np.roll(r, -1, axis=2)
    area2 = s[..., 0] * s_next[..., 1] - s[..., 1] * s_next[..., 0]  # A_i
    dot = s[..., 0] * s_next[..., 0] + s[..., 1] * s_next[..., 1]  # D_i
    # t = A / (r r' + D) = (r r' - D) / A, since (r r' + D)(r r' - D) = A^2. The
    # first form cancels catastrophically when the angle nears pi (x close to
    # edge i, D < 0), the second when it nears 0 (A ~ 0, D > 0), so take the
    # cancellation-free one. Its denominator is never zero strictly inside:
    # r r' + D >= r r' > 0 when D >= 0, and A != 0 when D < 0.
    rr = r * r_next
    use_cos = dot >= 0.0
    num = np.where(use_cos, area2, rr - dot)  # (c, q, n)
    den = np.where(use_cos, rr + dot, area2)
    tan_half = num / den  # (c, q, n)
    tan_sum = np.roll(tan_half, 1, axis=2) + tan_half  # t_{i-1} + t_i
    w = tan_sum / r
    w_total = w.sum(axis=2, keepdims=True)  # (c, q, 1)
    N = w / w_total

    # Gradients with respect to x (ds_i/dx = -I).
    edge = np.roll(polygons, -1, axis=1) - polygons  # (c, n, 2) v_{i+1} - v_i
    grad_area2 = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)[:, None]  # (c, 1, n, 2)
    grad_dot = -(s + s_next)  # (c, q, n, 2)
    grad_r = -s / r[..., None]
    grad_rr = grad_r * r_next[..., None] + r[..., None] * np.roll(grad_r, -1, axis=2)
    grad_area2 = np.broadcast_to(grad_area2, grad_rr.shape)
    use_cos = use_cos[..., None]
    grad_num = np.where(use_cos, grad_area2, grad_rr - grad_dot)
    grad_den = np.where(use_cos, grad_rr + grad_dot, grad_area2)
    grad_tan = (grad_num - tan_half[..., None] * grad_den) / den[..., None]
    grad_tan_sum = np.roll(grad_tan, 1, axis=2) + grad_tan
    grad_w = (grad_tan_sum - w[..., None] * grad_r) / r[..., None]
    grad_w_total = grad_w.sum(axis=2, keepdims=True)  # (c, q, 1, 2)
    dN = (grad_w - N[..., None] * grad_w_total) / w_total[..., None]
    return N, dN


@numba.njit(cache=True, nogil=True)
def _mvc_kernel(polygons, points, N, dN):  # pragma: no cover - compiled
    """Fill N (c, q, n) and dN (c, q, n, 2); the loop form of mvc_batch_numpy."""
    c, q, n = points.shape[0], points.shape[1], polygons.shape[1]
    sx, sy, inv_r = np.empty(n), np.empty(n), np.empty(n)
    t, gtx, gty = np.empty(n), np.empty(n), np.empty(n)
    w, gwx, gwy = np.empty(n), np.empty(n), np.empty(n)
    for e in range(c):
        for k in range(q):
            for i in range(n):
                sx[i] = polygons[e, i, 0] - points[e, k, 0]
                sy[i] = polygons[e, i, 1] - points[e, k, 1]
                inv_r[i] = 1.0 / np.sqrt(sx[i] * sx[i] + sy[i] * sy[i])
            for i in range(n):
                j = i + 1 if i + 1 < n else 0
                area2 = sx[i] * sy[j] - sy[i] * sx[j]
                dot = sx[i] * sx[j] + sy[i] * sy[j]
                rr = 1.0 / (inv_r[i] * inv_r[j])
                # gradient of r_i r_j, with grad r_i = -s_i / r_i
                grrx = -rr * (sx[i] * inv_r[i] * inv_r[i] + sx[j] * inv_r[j] * inv_r[j])
                grry = -rr * (sy[i] * inv_r[i] * inv_r[i] + sy[j] * inv_r[j] * inv_r[j])
                gax = sy[i] - sy[j]  # gradient of A_i = (v_i,y - v_j,y, v_j,x - v_i,x)
                gay = sx[j] - sx[i]
                gdx = -(sx[i] + sx[j])  # gradient of D_i
                gdy = -(sy[i] + sy[j])
                if dot >= 0.0:  # same branch choice as mvc_batch_numpy
                    num, den = area2, rr + dot
                    gnx, gny, gmx, gmy = gax, gay, grrx + gdx, grry + gdy
                else:
                    num, den = rr - dot, area2
                    gnx, gny, gmx, gmy = grrx - gdx, grry - gdy, gax, gay
                inv_den = 1.0 / den
                t[i] = num * inv_den
                gtx[i] = (gnx - t[i] * gmx) * inv_den
                gty[i] = (gny - t[i] * gmy) * inv_den
            total, gtotx, gtoty = 0.0, 0.0, 0.0
            for i in range(n):
                h = i - 1 if i > 0 else n - 1
                w[i] = (t[h] + t[i]) * inv_r[i]
                gwx[i] = (gtx[h] + gtx[i] + w[i] * sx[i] * inv_r[i]) * inv_r[i]
                gwy[i] = (gty[h] + gty[i] + w[i] * sy[i] * inv_r[i]) * inv_r[i]
                total += w[i]
                gtotx += gwx[i]
                gtoty += gwy[i]
            inv_total = 1.0 / total
            for i in range(n):
                Ni = w[i] * inv_total
                N[e, k, i] = Ni
                dN[e, k, i, 0] = (gwx[i] - Ni * gtotx) * inv_total
                dN[e, k, i, 1] = (gwy[i] - Ni * gtoty) * inv_total
