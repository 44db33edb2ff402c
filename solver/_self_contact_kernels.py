"""Numba kernels of self-contact between boundary segments (private).

Each kernel has a plain NumPy twin in :mod:`solver.self_contact`
(:func:`~solver.self_contact.normal_self_contact_numpy`,
:func:`~solver.self_contact.friction_self_contact_numpy`) that the tests compare
against. The kernels write into arrays the caller allocated and never raise.

One contact point per (slave node s, master edge a -> b) pair (``docs/contact.md``,
"Self-contact"). With z = (s, a, b) (6 dofs), e = b - a, L = |e| and
r = s - a - xi0 e, both gaps are a bilinear form of (e, r) over L:

* normal gap g = e^T M r / L with M = [[0, -1], [1, 0]]: the distance of s to the
  line of the master edge along its outward normal (the material is on the left of
  a -> b), negative when s is inside the master's material (xi0 plays no part);
* tangential gap g_T = e^T r / L: how far s has slid along the master from the
  master's material point at parameter xi0 (the stick anchor).

Both are smooth in z, so their gradients and Hessians follow from the quotient rule
with no case distinction; both sides move and the tangent is exact.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Frozen-flag values (the same meaning as for the disc contact).
FREE, FROZEN_ON, FROZEN_OFF = 0, 1, 2


@njit(cache=True)
def _gap_derivatives(z, normal, xi0, grad, hess):
    """Gap (normal or tangential), its gradient (6,) and Hessian (6, 6) on z = (s, a, b).

    Returns
    -------
    g, xi : float
        The gap (mm) and the projection parameter of s on a -> b (-).
    """
    ex, ey = z[4] - z[2], z[5] - z[3]
    length2 = ex * ex + ey * ey
    length = math.sqrt(length2)
    rx, ry = z[0] - z[2] - xi0 * ex, z[1] - z[3] - xi0 * ey
    xi = ((z[0] - z[2]) * ex + (z[1] - z[3]) * ey) / length2
    # c = e^T M r; dc = E^T M r + R^T M^T e; E, R are the linear maps z -> e, z -> r.
    if normal:
        c = ey * rx - ex * ry
        mr = (-ry, rx)  # M r
        mte = (ey, -ex)  # M^T e
    else:
        c = ex * rx + ey * ry
        mr = (rx, ry)
        mte = (ex, ey)
    # Rows of E and R per dof: E = [0, 0, -1, 0, 1, 0] per component, R = [1, 0, -(1-xi0), 0, -xi0, 0].
    ecoef = (0.0, 0.0, -1.0, -1.0, 1.0, 1.0)
    rcoef = (1.0, 1.0, -(1.0 - xi0), -(1.0 - xi0), -xi0, -xi0)
    dc = np.empty(6)
    dl = np.empty(6)
    for i in range(6):
        k = i % 2
        dc[i] = ecoef[i] * mr[k] + rcoef[i] * mte[k]
        dl[i] = ecoef[i] * (ex if k == 0 else ey) / length
    g = c / length
    ux, uy = ex / length, ey / length
    for i in range(6):
        grad[i] = dc[i] / length - c * dl[i] / length2
    for i in range(6):
        ki = i % 2
        for j in range(6):
            kj = j % 2
            # d2c = E^T M R + R^T M^T E, entry (i, j) couples components ki, kj.
            if normal:
                m_kij = 0.0 if ki == kj else (-1.0 if ki == 0 else 1.0)  # M[ki, kj]
                m_kji = 0.0 if ki == kj else (-1.0 if kj == 0 else 1.0)  # M[kj, ki]
            else:
                m_kij = 1.0 if ki == kj else 0.0
                m_kji = m_kij
            d2c = ecoef[i] * rcoef[j] * m_kij + rcoef[i] * ecoef[j] * m_kji
            proj = (1.0 if ki == kj else 0.0) - (ux if ki == 0 else uy) * (ux if kj == 0 else uy)
            d2l = ecoef[i] * ecoef[j] * proj / length
            hess[i, j] = (
                d2c / length - (dc[i] * dl[j] + dl[i] * dc[j]) / length2
                - c * d2l / length2 + 2.0 * c * dl[i] * dl[j] / (length2 * length)
            )
    return g, xi


@njit(cache=True)
def _positions(x, s, a, b, z):
    z[0], z[1] = x[s, 0], x[s, 1]
    z[2], z[3] = x[a, 0], x[a, 1]
    z[4], z[5] = x[b, 0], x[b, 1]


@njit(cache=True)
def _emit(f6, k66, dofs, free_of, force, rows, cols, vals, count):
    """Add a pair's force (6,) to ``force`` and its tangent (6, 6) to the triplets."""
    for i in range(6):
        force[dofs[i]] += f6[i]
    for i in range(6):
        ri = free_of[dofs[i]]
        if ri < 0:
            continue
        for j in range(6):
            cj = free_of[dofs[j]]
            if cj < 0:
                continue
            rows[count], cols[count], vals[count] = ri, cj, k66[i, j]
            count += 1
    return count


@njit(cache=True)
def normal_self_contact(
    x, pair_node, pair_edge, edges, free_of, pair_eps, w, lam, mode, eligible,
    force, rows, cols, vals, gap, xi, pressure, active,
):
    """Frictionless augmented-Lagrangian node-to-segment self-contact.

    Parameters
    ----------
    x : ndarray, shape (p, 2)
        Current node positions (mm).
    pair_node, pair_edge : ndarray of int, shape (m,)
        Slave node and master boundary edge of each pair.
    edges : ndarray of int, shape (ne, 2)
        Boundary edges, material on the left.
    free_of : ndarray of int, shape (ndof,)
        Free index of each dof, -1 if fixed.
    pair_eps, w : ndarray, shape (m,)
        Penalty (N/mm^3) and weight (mm^2).
    lam : ndarray, shape (m,)
        Normal multiplier (MPa, >= 0).
    mode : ndarray of int8, shape (m,)
        FREE, FROZEN_ON or FROZEN_OFF.
    eligible : ndarray of bool, shape (m,)
        A free pair acts only if eligible (its node was not deep behind the edge at
        the start of the increment: such a node is on another face) and while s
        projects onto the edge (0 <= xi <= 1).
    force : ndarray, shape (ndof,)
        Receives the contact force (N), added in place.
    rows, cols, vals : ndarray, shape (36 m,)
        Out: tangent triplets (free indices, N/mm).
    gap, xi, pressure : ndarray, shape (m,)
        Out: normal gap (mm), projection parameter (-), pressure (MPa, 0 if inactive).
    active : ndarray of bool, shape (m,)
        Out.

    Returns
    -------
    energy : float
        sum w (<lam - eps g>+^2 - lam^2) / (2 eps) (N mm).
    count : int
        Number of triplets written.
    """
    energy = 0.0
    count = 0
    z = np.empty(6)
    grad = np.empty(6)
    hess = np.empty((6, 6))
    f6 = np.empty(6)
    k66 = np.empty((6, 6))
    dofs = np.empty(6, dtype=np.int64)
    for q in range(pair_node.size):
        s, a, b = pair_node[q], edges[pair_edge[q], 0], edges[pair_edge[q], 1]
        _positions(x, s, a, b, z)
        g, t = _gap_derivatives(z, True, 0.0, grad, hess)
        gap[q], xi[q] = g, t
        eps = pair_eps[q]
        energy -= w[q] * lam[q] * lam[q] / (2.0 * eps)
        trial = lam[q] - eps * g
        if mode[q] == FREE:
            on = trial > 0.0 and eligible[q] and t >= 0.0 and t <= 1.0
        else:
            on = mode[q] == FROZEN_ON
        active[q] = on
        pressure[q] = trial if on else 0.0
        if not on:
            continue
        wq = w[q]
        energy += wq * trial * trial / (2.0 * eps)
        for i in range(6):
            f6[i] = -wq * trial * grad[i]
            for j in range(6):
                k66[i, j] = wq * (eps * grad[i] * grad[j] - trial * hess[i, j])
        dofs[0], dofs[1], dofs[2], dofs[3], dofs[4], dofs[5] = 2 * s, 2 * s + 1, 2 * a, 2 * a + 1, 2 * b, 2 * b + 1
        count = _emit(f6, k66, dofs, free_of, force, rows, cols, vals, count)
    return energy, count


@njit(cache=True)
def friction_self_contact(
    x, pair_node, pair_edge, edges, free_of, pair_eps, w, active, pressure,
    lam_t, xi0, anchored, fmode, mu, eps_t_factor, count,
    force, rows, cols, vals, tau, trial, slip,
):
    """Coulomb friction by return mapping at active, anchored pairs.

    The slip is g_T = e^. (s - x_m(xi0)): how far the slave node moved along the master
    edge from the master's material point at the anchor xi0. Trial traction
    lam_t + eps_t g_T; stick if |trial| <= mu p, else slip with mu p sign(trial). The
    force w tau dg_T/dz and the consistent tangent w (dg_T dtau^T + tau d2g_T), with
    dtau = eps_t dg_T in stick and -mu eps sign(trial) dg in slip (unsymmetric), are
    added to ``force`` and to the triplets from position ``count`` on.

    Parameters
    ----------
    x, pair_node, pair_edge, edges, free_of, pair_eps, w
        As in :func:`normal_self_contact`.
    active, pressure : ndarray, shape (m,)
        Outputs of :func:`normal_self_contact` at the same configuration.
    lam_t, xi0 : ndarray, shape (m,)
        Tangential multiplier (MPa) and anchor on the master edge (-).
    anchored : ndarray of bool, shape (m,)
    fmode : ndarray of int8, shape (m,)
        FREE, FROZEN_ON (frozen stick) or FROZEN_OFF (frozen slip).
    mu, eps_t_factor : float
    count : int
        Triplets already written.
    tau, trial : ndarray, shape (m,)
        Out: traction and trial traction (MPa), 0 where friction does not act.
    slip : ndarray of bool, shape (m,)
        Out.

    Returns
    -------
    int
        Triplets written in total.
    """
    z = np.empty(6)
    gn = np.empty(6)
    hn = np.empty((6, 6))
    gt_grad = np.empty(6)
    ht = np.empty((6, 6))
    f6 = np.empty(6)
    k66 = np.empty((6, 6))
    dtau = np.empty(6)
    dofs = np.empty(6, dtype=np.int64)
    for q in range(pair_node.size):
        tau[q], trial[q], slip[q] = 0.0, 0.0, False
        if not active[q] or not anchored[q]:
            continue
        s, a, b = pair_node[q], edges[pair_edge[q], 0], edges[pair_edge[q], 1]
        _positions(x, s, a, b, z)
        _gap_derivatives(z, True, 0.0, gn, hn)
        gt, _ = _gap_derivatives(z, False, xi0[q], gt_grad, ht)
        eps = pair_eps[q]
        eps_t = eps_t_factor * eps
        tr = lam_t[q] + eps_t * gt
        limit = mu * max(pressure[q], 0.0)
        slipping = abs(tr) > limit if fmode[q] == FREE else fmode[q] == FROZEN_OFF
        if slipping:
            sign = 1.0 if tr >= 0.0 else -1.0
            value = sign * limit
            coef = -sign * mu * eps if pressure[q] > 0.0 else 0.0
            for i in range(6):
                dtau[i] = coef * gn[i]
        else:
            value = tr
            for i in range(6):
                dtau[i] = eps_t * gt_grad[i]
        tau[q], trial[q], slip[q] = value, tr, slipping
        wq = w[q]
        for i in range(6):
            f6[i] = wq * value * gt_grad[i]
            for j in range(6):
                k66[i, j] = wq * (gt_grad[i] * dtau[j] + value * ht[i, j])
        dofs[0], dofs[1], dofs[2], dofs[3], dofs[4], dofs[5] = 2 * s, 2 * s + 1, 2 * a, 2 * a + 1, 2 * b, 2 * b + 1
        count = _emit(f6, k66, dofs, free_of, force, rows, cols, vals, count)
    return count


@njit(cache=True)
def crossing_depths(x, edges, pair_i, pair_j, out):
    """Overlap depth of pairs of boundary edges (0 where they do not cross).

    Two segments cross when each one's ends lie on opposite sides of the other's line.
    The depth is the smaller over the two segments of how far its deeper end lies
    behind the other (into the other's material, along its outward normal).
    """
    for q in range(pair_i.size):
        a0, a1 = edges[pair_i[q], 0], edges[pair_i[q], 1]
        b0, b1 = edges[pair_j[q], 0], edges[pair_j[q], 1]
        pax, pay, qax, qay = x[a0, 0], x[a0, 1], x[a1, 0], x[a1, 1]
        pbx, pby, qbx, qby = x[b0, 0], x[b0, 1], x[b1, 0], x[b1, 1]
        eax, eay, ebx, eby = qax - pax, qay - pay, qbx - pbx, qby - pby
        la, lb = math.sqrt(eax * eax + eay * eay), math.sqrt(ebx * ebx + eby * eby)
        out[q] = 0.0
        if la <= 0.0 or lb <= 0.0:
            continue
        # Signed distances (outward normal = e rotated by -90 degrees) of b's ends to a, and back.
        d_b0 = (eay * (pbx - pax) - eax * (pby - pay)) / la
        d_b1 = (eay * (qbx - pax) - eax * (qby - pay)) / la
        d_a0 = (eby * (pax - pbx) - ebx * (pay - pby)) / lb
        d_a1 = (eby * (qax - pbx) - ebx * (qay - pby)) / lb
        if d_b0 * d_b1 >= 0.0 or d_a0 * d_a1 >= 0.0:
            continue
        out[q] = min(-min(d_b0, d_b1), -min(d_a0, d_a1))
