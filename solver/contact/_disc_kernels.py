"""Numba kernels of the contact integrals (private).

Each kernel has a plain NumPy twin in :mod:`solver.contact.discs`
(:func:`~solver.contact.discs.normal_contact_numpy`, :func:`~solver.contact.discs.friction_contact_numpy`)
that the tests compare against. The kernels write into arrays the caller allocated,
allocate nothing per pair and never raise: a disc centre exactly on an edge gets the
reversed outward normal instead of a division by zero.

One contact point per (edge, disc) pair, at the closest point of the straight edge
segment a -> b to the disc centre c (``docs/contact.md``):

* xi = clamp((c - a).(b - a) / L^2, 0, 1); regime INTERIOR for 0 < xi < 1, VERTEX for
  xi = 0 (the point is node a); for xi = 1 the vertex belongs to the next boundary
  edge (regime OWNED_BY_NEXT, no force), so every vertex is counted once;
* gap g = |q - c| - R with q = a + xi (b - a), normal n = (q - c) / |q - c|;
* pressure p = lam - eps g when active (MPa); weight w = reference length x thickness
  (mm^2), so w p is the pair's force (N);
* force (gradient of the energy, the "internal force" convention of
  :func:`solver.mechanics.assembly.assemble`) -w p [(1 - xi) n, xi n] on the dofs (a, b).

The consistent tangent of the interior regime includes the rotation of the edge
normal and the sliding of the closest point along the edge:
d2g/dz2 = -(A Ne^T + Ne A^T) / L - (d / L^2) Ne Ne^T with A = [(1 - xi) e^, xi e^],
Ne = [-n, n] (z = (a, b), e^ the edge direction, d = |q - c|).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Frozen-flag values shared with :mod:`solver.contact.discs`.
FREE, FROZEN_ON, FROZEN_OFF = 0, 1, 2
#: Where the closest point lies.
INTERIOR, VERTEX, OWNED_BY_NEXT = 0, 1, 2


@njit(cache=True, nogil=True)
def _scatter_block(f4, k44, dofs, slots, force, data):
    """Add a pair's force (4,) and tangent (4, 4) to the edge's dofs and CSR slots."""
    for i in range(4):
        force[dofs[i]] += f4[i]
        for j in range(4):
            slot = slots[4 * i + j]
            if slot >= 0:
                data[slot] += k44[i, j]


@njit(cache=True, nogil=True)
def _closest(ax, ay, bx, by, cx, cy):
    """Closest point parameter and regime of segment a -> b to c."""
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    t = ((cx - ax) * ex + (cy - ay) * ey) / length2 if length2 > 0.0 else 0.0
    if t >= 1.0:
        return 1.0, OWNED_BY_NEXT
    if t <= 0.0:
        return 0.0, VERTEX
    return t, INTERIOR


@njit(cache=True, nogil=True)
def _length_direction(ex, ey):
    """Length of the edge vector (ex, ey) and its unit direction ((1, 0) for a point)."""
    length = math.sqrt(ex * ex + ey * ey)
    if length > 0.0:
        return length, ex / length, ey / length
    return length, 1.0, 0.0


@njit(cache=True, nogil=True)
def normal_contact(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_eps, w, lam, mode,
    force, data, gap, pressure, normal, dist, xi, regime, active,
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
        Global dofs (a_x, a_y, b_x, b_y) of each edge.
    edge_slots : ndarray of int, shape (ne, 16)
        Position in the tangent's ``data`` of every entry of the edge's 4 x 4 block
        (row-major), -1 where a dof is fixed.
    pair_edge, pair_disc : ndarray of int, shape (m,)
    pair_eps, w : ndarray, shape (m,)
        Penalty (N/mm^3) and weight (mm^2).
    lam : ndarray, shape (m,)
        Normal multiplier (MPa, >= 0).
    mode : ndarray of int8, shape (m,)
        FREE (active set from the sign of the trial pressure), FROZEN_ON or FROZEN_OFF.
    force : ndarray, shape (ndof,)
        Zeroed by the caller; receives the contact force (N).
    data : ndarray, shape (nnz,)
        Tangent values; the contact tangent (N/mm) is added in place.
    gap, pressure, dist, xi : ndarray, shape (m,)
        Out: exact segment gap (mm), pressure (MPa, 0 if inactive), |q - c| (mm),
        closest-point parameter (-).
    normal : ndarray, shape (m, 2)
        Out: unit normal n.
    regime : ndarray of int8, shape (m,)
        Out: INTERIOR, VERTEX or OWNED_BY_NEXT.
    active : ndarray of bool, shape (m,)
        Out.

    Returns
    -------
    float
        Contact energy sum w (<lam - eps g>+^2 - lam^2) / (2 eps) (N mm).
    """
    energy = 0.0
    f4 = np.empty(4)
    k44 = np.empty((4, 4))
    for q in range(pair_edge.size):
        e = pair_edge[q]
        d = pair_disc[q]
        na, nb = edges[e, 0], edges[e, 1]
        ax, ay, bx, by = x[na, 0], x[na, 1], x[nb, 0], x[nb, 1]
        cx, cy, radius = discs[d, 0], discs[d, 1], discs[d, 2]
        eps = pair_eps[q]
        t, where = _closest(ax, ay, bx, by, cx, cy)
        ex, ey = bx - ax, by - ay
        rx, ry = ax + t * ex - cx, ay + t * ey - cy
        r = math.sqrt(rx * rx + ry * ry)
        # Most pairs are far and open: the edge length (a square root and two divisions)
        # is needed only for a centre on the edge and for the tangent of an active pair.
        # 2 (|ex| + |ey|) bounds the length from above, so r above that bound is above tiny.
        if r > 2e-14 * (radius + abs(ex) + abs(ey)):
            nx, ny = rx / r, ry / r
            length = -1.0  # not yet computed
        else:
            length, ux, uy = _length_direction(ex, ey)
            if r > 1e-14 * (radius + length):
                nx, ny = rx / r, ry / r
            else:  # centre on the edge: push inwards, along minus the outward normal
                nx, ny = -uy, ux
        g = r - radius
        gap[q], dist[q], xi[q], regime[q] = g, r, t, where
        normal[q, 0], normal[q, 1] = nx, ny
        if lam[q] != 0.0:  # (an open pair without multiplier adds exactly zero)
            energy -= w[q] * lam[q] * lam[q] / (2.0 * eps)
        trial = lam[q] - eps * g
        on = trial > 0.0 if mode[q] == FREE else mode[q] == FROZEN_ON
        on = on and where != OWNED_BY_NEXT
        active[q] = on
        pressure[q] = trial if on else 0.0
        if not on:
            continue
        if length < 0.0:
            length, ux, uy = _length_direction(ex, ey)
        tiny = 1e-14 * (radius + length)
        wq = w[q]
        energy += wq * trial * trial / (2.0 * eps)
        nq = ((1.0 - t) * nx, (1.0 - t) * ny, t * nx, t * ny)  # dg/dz
        for i in range(4):
            f4[i] = -wq * trial * nq[i]
            for j in range(4):
                k44[i, j] = wq * eps * nq[i] * nq[j]
        rr = max(r, tiny)
        if where == VERTEX:
            # d2g/da2 = (I - n n^T) / r on node a only
            k44[0, 0] -= wq * trial * (1.0 - nx * nx) / rr
            k44[0, 1] += wq * trial * nx * ny / rr
            k44[1, 0] += wq * trial * nx * ny / rr
            k44[1, 1] -= wq * trial * (1.0 - ny * ny) / rr
        else:
            A = ((1.0 - t) * ux, (1.0 - t) * uy, t * ux, t * uy)
            Ne = (-nx, -ny, nx, ny)
            for i in range(4):
                for j in range(4):
                    h = -(A[i] * Ne[j] + Ne[i] * A[j]) / length - r / (length * length) * Ne[i] * Ne[j]
                    k44[i, j] -= wq * trial * h
        _scatter_block(f4, k44, edge_dofs[e], edge_slots[e], force, data)
    return energy


@njit(cache=True, nogil=True)
def friction_contact(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_eps, w,
    active, pressure, normal, dist, xi, regime, gap,
    lam_t, xi0, theta0, anchor, fmode, mu, eps_t_factor,
    force, data, tau, trial, slip, theta, grad,
):
    """Coulomb friction by return mapping at active pairs anchored in the current regime.

    Slip is measured against the disc: the tangential gap is the arc length on the
    disc from the anchor to the current contact point minus the distance the contact
    point moved along the edge, g_T = R (theta - theta0) - (t . e^) L (xi - xi0)
    (t = n rotated by +90 degrees, e^ the edge direction, L its current length), so
    rolling without slip gives g_T = 0. At a vertex the material point is the node
    itself and g_T = R (theta - theta0). Trial traction lam_t + eps_t g_T; stick if
    |trial| <= mu p, else slip with mu p sign(trial). The force w tau dg_T/dz is added
    to ``force`` and the consistent tangent (unsymmetric in slip) to ``data``.

    Parameters
    ----------
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_eps, w
        As in :func:`normal_contact`.
    active, pressure, normal, dist, xi, regime, gap : ndarray, shape (m,)
        Outputs of :func:`normal_contact` at the same configuration.
    lam_t, xi0, theta0 : ndarray, shape (m,)
        Tangential multiplier (MPa) and the anchor: edge parameter and disc angle (rad).
    anchor : ndarray of int8, shape (m,)
        Regime the anchor was set in, -1 if none. Friction acts only where the pair is
        active and still in that regime.
    fmode : ndarray of int8, shape (m,)
        FREE, FROZEN_ON (frozen stick) or FROZEN_OFF (frozen slip).
    mu, eps_t_factor : float
        Coulomb coefficient; tangential over normal penalty.
    force, data : ndarray
        Accumulated in place (N, N/mm).
    tau, trial, theta : ndarray, shape (m,)
        Out: traction, trial traction (MPa), contact angle on the disc (rad); 0 where
        friction does not act.
    slip : ndarray of bool, shape (m,)
        Out.
    grad : ndarray, shape (m, 4)
        Out: dg_T/dz on the edge's dofs (-); 0 where friction does not act.
    """
    f4 = np.empty(4)
    k44 = np.empty((4, 4))
    G = np.empty(4)
    dtau = np.empty(4)
    for q in range(pair_edge.size):
        tau[q], trial[q], theta[q], slip[q] = 0.0, 0.0, 0.0, False
        for i in range(4):
            grad[q, i] = 0.0
        if not active[q] or anchor[q] != regime[q]:
            continue
        e = pair_edge[q]
        radius = discs[pair_disc[q], 2]
        eps = pair_eps[q]
        eps_t = eps_t_factor * eps
        na, nb = edges[e, 0], edges[e, 1]
        ex, ey = x[nb, 0] - x[na, 0], x[nb, 1] - x[na, 1]
        length = math.sqrt(ex * ex + ey * ey)
        ux, uy = ex / length, ey / length
        nx, ny = normal[q, 0], normal[q, 1]
        tx, ty = -ny, nx
        r = max(dist[q], 1e-14 * (radius + length))
        t = xi[q]
        th = math.atan2(ny, nx)
        dth = th - theta0[q]
        dth -= 2.0 * math.pi * math.floor((dth + math.pi) / (2.0 * math.pi))
        nq = ((1.0 - t) * nx, (1.0 - t) * ny, t * nx, t * ny)
        sigma, shift = 1.0, 0.0
        if regime[q] == VERTEX:
            gt = radius * dth
            G[0], G[1], G[2], G[3] = radius / r * tx, radius / r * ty, 0.0, 0.0
        else:
            sigma = 1.0 if tx * ux + ty * uy >= 0.0 else -1.0
            shift = t - xi0[q]
            gt = radius * dth - sigma * length * shift
            Ne = (-nx, -ny, nx, ny)
            Ee = (-ux, -uy, ux, uy)
            A = ((1.0 - t) * ux, (1.0 - t) * uy, t * ux, t * uy)
            for i in range(4):
                G[i] = sigma * (A[i] + gap[q] / length * Ne[i] - shift * Ee[i])
        tr = lam_t[q] + eps_t * gt
        limit = mu * max(pressure[q], 0.0)
        slipping = abs(tr) > limit if fmode[q] == FREE else fmode[q] == FROZEN_OFF
        if slipping:
            s = 1.0 if tr >= 0.0 else -1.0
            value = s * limit
            coef = -s * mu * eps if pressure[q] > 0.0 else 0.0  # d tau = s mu dp, dp = -eps dg
            for i in range(4):
                dtau[i] = coef * nq[i]
        else:
            value = tr
            for i in range(4):
                dtau[i] = eps_t * G[i]
        tau[q], trial[q], theta[q], slip[q] = value, tr, th, slipping
        wq = w[q]
        for i in range(4):
            grad[q, i] = G[i]
            f4[i] = wq * value * G[i]
            for j in range(4):
                k44[i, j] = wq * G[i] * dtau[j]
        if regime[q] == VERTEX:
            h = -radius / (r * r)  # d2 g_T / da2 = h (n t^T + t n^T)
            k44[0, 0] += wq * value * h * 2.0 * nx * tx
            k44[0, 1] += wq * value * h * (nx * ty + tx * ny)
            k44[1, 0] += wq * value * h * (ny * tx + ty * nx)
            k44[1, 1] += wq * value * h * 2.0 * ny * ty
        else:
            Ne = (-nx, -ny, nx, ny)
            Ee = (-ux, -uy, ux, uy)
            g_over_l = gap[q] / length
            for i in range(4):
                for j in range(4):
                    m = (
                        nq[i] * Ne[j] + Ne[i] * nq[j]
                        - g_over_l * (Ne[i] * Ee[j] + Ee[i] * Ne[j])
                        - shift * Ne[i] * Ne[j]
                    )
                    k44[i, j] += wq * value * sigma / length * m
        _scatter_block(f4, k44, edge_dofs[e], edge_slots[e], force, data)


@njit(cache=True, nogil=True)
def centres_inside(x, edges, discs, disc_ids, inside):
    """Crossing-number test of disc centres against the closed boundary loops.

    Parameters
    ----------
    x : ndarray, shape (p, 2)
        Current node positions (mm).
    edges : ndarray of int, shape (ne, 2)
    discs : ndarray, shape (k, 3)
        Current discs (mm).
    disc_ids : ndarray of int, shape (j,)
        Discs to test.
    inside : ndarray of bool, shape (j,)
        Out: the centre lies inside the material.
    """
    for i in range(disc_ids.size):
        cx, cy = discs[disc_ids[i], 0], discs[disc_ids[i], 1]
        count = 0
        for e in range(edges.shape[0]):
            ax, ay = x[edges[e, 0], 0], x[edges[e, 0], 1]
            bx, by = x[edges[e, 1], 0], x[edges[e, 1], 1]
            if (ay > cy) != (by > cy):
                if cx < ax + (cy - ay) * (bx - ax) / (by - ay):
                    count += 1
        inside[i] = count % 2 == 1


@njit(cache=True, nogil=True)
def pair_gaps(x, edges, pair_edge, pair_disc, discs, gaps):
    """Gap of every (edge, disc) pair: distance of the disc centre to the straight edge
    minus the radius (mm), into ``gaps`` (m,).

    The same formula as :func:`solver.contact.discs.segment_gaps` (its NumPy twin) in one pass
    without temporaries; the two may differ in the last bits (the twin's dot products
    may fuse multiply and add), so callers use it to pick candidates with a margin and
    evaluate those with the twin.
    """
    for q in range(pair_edge.size):
        e, d = pair_edge[q], pair_disc[q]
        ax, ay = x[edges[e, 0], 0], x[edges[e, 0], 1]
        ex, ey = x[edges[e, 1], 0] - ax, x[edges[e, 1], 1] - ay
        cx, cy = discs[d, 0], discs[d, 1]
        length2 = ex * ex + ey * ey
        t = ((cx - ax) * ex + (cy - ay) * ey) / (length2 if length2 > 0.0 else 1.0)
        t = min(max(t, 0.0), 1.0)
        rx, ry = ax + t * ex - cx, ay + t * ey - cy
        gaps[q] = math.sqrt(rx * rx + ry * ry) - discs[d, 2]
