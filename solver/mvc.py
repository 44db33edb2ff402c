"""Mean value coordinates (MVC) and their gradients on simple polygons.

Floater's mean value coordinates, in the signed form of Hormann & Floater
(2006) that stays valid for concave polygons: the half-angle tangents are
signed, so vertices seen "from behind" a reflex vertex get negative weights
while the coordinates still sum to one and reproduce linear fields exactly.
The formulas are those of ``paper-notes.md`` §4.2.

For a point x and vertices v_i (cyclic indices):

* s_i = v_i - x, r_i = |s_i|, A_i = det(s_i, s_{i+1}), D_i = s_i . s_{i+1};
* t_i = tan(alpha_i / 2) = A_i / (r_i r_{i+1} + D_i), alpha_i the signed angle
  subtended by edge (v_i, v_{i+1});
* w_i = (t_{i-1} + t_i) / r_i and N_i = w_i / sum_j w_j.

The gradients follow by the quotient rule. They are with respect to the
evaluation point, i.e. reference-configuration gradients dN/dX (1/mm) when the
polygon is an undeformed cell in mm.
"""

from __future__ import annotations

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
