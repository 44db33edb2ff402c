"""Numba kernels of the contact integrals (private).

Each kernel has a plain NumPy twin in :mod:`solver.contact`
(:func:`~solver.contact.normal_contact_numpy`, :func:`~solver.contact.friction_contact_numpy`)
that the tests compare against. The kernels write into arrays the caller allocated,
allocate nothing per contact point and never raise: a point that sits exactly on a
disc centre gets the reversed edge normal instead of a division by zero.

Conventions (see ``docs/contact.md``): a contact point ``k`` lies on boundary edge
``e = pair_edge[q]`` at parameter ``xi[k]`` and belongs to the pair ``q`` of that
edge with disc ``d = pair_disc[q]``; its weight ``w[k]`` (mm^2) is its share of the
reference edge length times the thickness. Gap g = |x - c| - R (mm), normal
n = (x - c)/|x - c|, pressure p = lam - eps g > 0 when active (MPa). The force
returned is the gradient of the contact energy, the "internal force" convention of
:func:`solver.assembly.assemble`: -w p n at the point, split (1 - xi, xi) to the
edge's nodes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Frozen-flag values shared with :mod:`solver.contact`.
FREE, FROZEN_ON, FROZEN_OFF = 0, 1, 2


@njit(cache=True)
def _scatter_point(x_force, k_point, xi, dofs, slots, force, data):
    """Add one point's force (2,) and tangent (2, 2) to the edge's four dofs."""
    shape = (1.0 - xi, xi)
    for a in range(2):
        for i in range(2):
            force[dofs[2 * a + i]] += shape[a] * x_force[i]
    for a in range(2):
        for i in range(2):
            row = 2 * a + i
            for b in range(2):
                for j in range(2):
                    slot = slots[4 * row + 2 * b + j]
                    if slot >= 0:
                        data[slot] += shape[a] * shape[b] * k_point[i, j]


@njit(cache=True)
def normal_contact(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_start, pair_eps,
    xi, w, lam, mode, force, data, gap, pressure, normal, dist, active, seg_gap,
):
    """Frictionless augmented-Lagrangian contact of boundary edges with rigid discs.

    Parameters
    ----------
    x : ndarray, shape (p, 2)
        Current node positions (mm).
    discs : ndarray, shape (k, 3)
        Current disc centres and radii (mm).
    edges : ndarray of int, shape (ne, 2)
        Boundary edges (local nodes, material on the left).
    edge_dofs : ndarray of int, shape (ne, 4)
        Global dofs of the edge's nodes.
    edge_slots : ndarray of int, shape (ne, 16)
        Position in the tangent's ``data`` of every entry of the edge's 4 x 4 block
        (row-major), -1 where a dof is fixed.
    pair_edge, pair_disc : ndarray of int, shape (m,)
    pair_start : ndarray of int, shape (m + 1,)
        Points of pair q are ``pair_start[q]:pair_start[q + 1]``.
    pair_eps : ndarray, shape (m,)
        Penalty (N/mm^3).
    xi, w, lam : ndarray, shape (n,)
        Edge parameter (-), weight (mm^2), normal multiplier (MPa, >= 0).
    mode : ndarray of int8, shape (n,)
        FREE (active set from the sign of the trial pressure), FROZEN_ON, FROZEN_OFF.
    force : ndarray, shape (ndof,)
        Zeroed by the caller; receives the contact force (N).
    data : ndarray, shape (nnz,)
        Tangent values; the contact tangent (N/mm) is added in place.
    gap, pressure, dist : ndarray, shape (n,)
        Out: gap (mm), pressure (MPa, 0 if inactive), distance to the centre (mm).
        Points of a pair that cannot be active are not evaluated: their gap is the
        pair's segment gap (a lower bound) and their distance 0.
    normal : ndarray, shape (n, 2)
        Out: unit normal (zero where not evaluated).
    active : ndarray of bool, shape (n,)
        Out.
    seg_gap : ndarray, shape (m,)
        Out: exact smallest gap of the whole edge segment to the disc (mm).

    Returns
    -------
    float
        Contact energy (N mm).
    """
    energy = 0.0
    k_point = np.empty((2, 2))
    f_point = np.empty(2)
    for q in range(pair_edge.size):
        e = pair_edge[q]
        d = pair_disc[q]
        na, nb = edges[e, 0], edges[e, 1]
        ax, ay = x[na, 0], x[na, 1]
        ex, ey = x[nb, 0] - ax, x[nb, 1] - ay
        cx, cy, radius = discs[d, 0], discs[d, 1], discs[d, 2]
        eps = pair_eps[q]
        length2 = ex * ex + ey * ey
        t = ((cx - ax) * ex + (cy - ay) * ey) / length2 if length2 > 0.0 else 0.0
        t = min(max(t, 0.0), 1.0)
        seg_gap[q] = math.hypot(ax + t * ex - cx, ay + t * ey - cy) - radius
        # Every point of the segment has g >= seg_gap: if even the largest multiplier
        # cannot make a point active, skip the pair (this is what keeps far pairs cheap).
        lam_max = 0.0
        forced = False
        for k in range(pair_start[q], pair_start[q + 1]):
            lam_max = max(lam_max, lam[k])
            forced = forced or mode[k] == FROZEN_ON
            energy -= w[k] * lam[k] * lam[k] / (2.0 * eps)
        if not forced and eps * seg_gap[q] >= lam_max:
            for k in range(pair_start[q], pair_start[q + 1]):
                gap[k] = seg_gap[q]
                pressure[k] = 0.0
                dist[k] = 0.0
                normal[k, 0] = 0.0
                normal[k, 1] = 0.0
                active[k] = False
            continue
        # Reversed outward edge normal: the fallback direction at a disc centre.
        length = math.sqrt(length2) if length2 > 0.0 else 1.0
        fallback_x, fallback_y = ey / length, -ex / length
        for k in range(pair_start[q], pair_start[q + 1]):
            px, py = ax + xi[k] * ex - cx, ay + xi[k] * ey - cy
            r = math.hypot(px, py)
            if r > 1e-14 * (radius + length):
                nx, ny = px / r, py / r
            else:
                nx, ny = -fallback_x, -fallback_y
            g = r - radius
            gap[k] = g
            dist[k] = r
            normal[k, 0] = nx
            normal[k, 1] = ny
            trial = lam[k] - eps * g
            on = trial > 0.0 if mode[k] == FREE else mode[k] == FROZEN_ON
            active[k] = on
            if not on:
                pressure[k] = 0.0
                continue
            pressure[k] = trial
            wk = w[k]
            energy += wk * trial * trial / (2.0 * eps)
            f_point[0] = -wk * trial * nx
            f_point[1] = -wk * trial * ny
            # d(-p n)/dx = eps n n^T - (p / r) (I - n n^T)
            soft = trial / max(r, 1e-14 * (radius + length))
            k_point[0, 0] = wk * (eps * nx * nx - soft * (1.0 - nx * nx))
            k_point[0, 1] = wk * (eps * nx * ny + soft * nx * ny)
            k_point[1, 0] = k_point[0, 1]
            k_point[1, 1] = wk * (eps * ny * ny - soft * (1.0 - ny * ny))
            _scatter_point(f_point, k_point, xi[k], edge_dofs[e], edge_slots[e], force, data)
    return energy


@njit(cache=True)
def friction_contact(
    discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_start, pair_eps,
    xi, w, active, pressure, normal, dist, lam_t, theta0, anchored, fmode, mu, eps_t_factor,
    force, data, tau, trial, slip, theta,
):
    """Coulomb friction by return mapping at the active, anchored contact points.

    The tangential gap is the arc length on the disc between the point's current
    projection and its anchor, g_T = R (theta - theta0); the trial traction is
    lam_t + eps_t g_T. Stick if |trial| <= mu p, else slip with traction mu p sign(trial).
    The force w tau R/r t (t = n rotated by +90 degrees) is added to ``force`` and the
    consistent, in slip unsymmetric, tangent to ``data``.

    Parameters
    ----------
    discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_start, pair_eps, xi, w
        As in :func:`normal_contact`.
    active, pressure, normal, dist : ndarray
        Outputs of :func:`normal_contact` at the same configuration.
    lam_t : ndarray, shape (n,)
        Tangential multiplier (MPa).
    theta0 : ndarray, shape (n,)
        Anchor angle on the disc (rad).
    anchored : ndarray of bool, shape (n,)
        The point has an anchor (was active at the last augmentation).
    fmode : ndarray of int8, shape (n,)
        FREE, FROZEN_ON (frozen stick) or FROZEN_OFF (frozen slip).
    mu, eps_t_factor : float
        Coulomb coefficient; tangential over normal penalty.
    force, data : ndarray
        Accumulated in place (N, N/mm).
    tau, trial, theta : ndarray, shape (n,)
        Out: traction, trial traction (MPa), current angle (rad); 0 where not evaluated.
    slip : ndarray of bool, shape (n,)
        Out.
    """
    f_point = np.empty(2)
    k_point = np.empty((2, 2))
    for q in range(pair_edge.size):
        e = pair_edge[q]
        d = pair_disc[q]
        radius = discs[d, 2]
        eps = pair_eps[q]
        eps_t = eps_t_factor * eps
        for k in range(pair_start[q], pair_start[q + 1]):
            tau[k] = 0.0
            trial[k] = 0.0
            theta[k] = 0.0
            slip[k] = False
            if not (active[k] and anchored[k]):
                continue
            nx, ny = normal[k, 0], normal[k, 1]
            tx, ty = -ny, nx
            r = max(dist[k], 1e-14 * (radius + 1.0))
            th = math.atan2(ny, nx)
            theta[k] = th
            dth = th - theta0[k]
            dth -= 2.0 * math.pi * math.floor((dth + math.pi) / (2.0 * math.pi))
            tr = lam_t[k] + eps_t * radius * dth
            trial[k] = tr
            limit = mu * max(pressure[k], 0.0)
            slipping = abs(tr) > limit if fmode[k] == FREE else fmode[k] == FROZEN_OFF
            slip[k] = slipping
            gx, gy = radius / r * tx, radius / r * ty  # d g_T / dx
            h = -radius / (r * r)  # d G / dx = h (n t^T + t n^T)
            wk = w[k]
            if slipping:
                s = 1.0 if tr >= 0.0 else -1.0
                value = s * limit
                # d tau / dx = s mu dp/dx = -s mu eps n (zero in tension, where limit = 0)
                coef = -s * mu * eps if pressure[k] > 0.0 else 0.0
                dtx, dty = coef * nx, coef * ny
            else:
                value = tr
                dtx, dty = eps_t * gx, eps_t * gy
            tau[k] = value
            f_point[0] = wk * value * gx
            f_point[1] = wk * value * gy
            k_point[0, 0] = wk * (gx * dtx + value * h * 2.0 * nx * tx)
            k_point[0, 1] = wk * (gx * dty + value * h * (nx * ty + tx * ny))
            k_point[1, 0] = wk * (gy * dtx + value * h * (ny * tx + ty * nx))
            k_point[1, 1] = wk * (gy * dty + value * h * 2.0 * ny * ty)
            _scatter_point(f_point, k_point, xi[k], edge_dofs[e], edge_slots[e], force, data)
