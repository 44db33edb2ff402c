"""Numba kernels of self-contact between boundary segments (private).

Each kernel has a plain NumPy twin in :mod:`solver.contact.self_contact`
(:func:`~solver.contact.self_contact.normal_self_contact_numpy`,
:func:`~solver.contact.self_contact.friction_self_contact_numpy`) that the tests compare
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
        out[q] = _crossing_depth(x, edges, pair_i[q], pair_j[q])


# -- broad phase: a uniform grid over the current boundary -----------------------------------
#
# Both searches below bin the boundary edges into square grid cells of side h (at least
# the longest edge plus twice the padding, so an edge's padded box covers at most 2 x 2
# cells), as a compressed list per cell. A point within ``pad`` of an edge lies in a cell
# that edge's padded box covers, so looking only at the edges of the point's own cell
# misses no pair. The grid has at most MAX_CELLS_PER_EDGE cells per edge (h grows to
# keep it so when the boundary spreads), so the cost stays linear in the boundary size.

#: Grid cells per boundary edge, at most.
MAX_CELLS_PER_EDGE = 4


@njit(cache=True)
def _grid_frame(x, nodes, edges, pad):
    """Origin (x0, y0), cell size h and cell counts (nx, ny) of the grid over the boundary."""
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for k in range(nodes.size):
        px, py = x[nodes[k], 0], x[nodes[k], 1]
        x0, y0, x1, y1 = min(x0, px), min(y0, py), max(x1, px), max(y1, py)
    longest = 0.0
    for m in range(edges.shape[0]):
        dx = x[edges[m, 1], 0] - x[edges[m, 0], 0]
        dy = x[edges[m, 1], 1] - x[edges[m, 0], 1]
        longest = max(longest, math.sqrt(dx * dx + dy * dy))
    x0, y0 = x0 - pad, y0 - pad
    width, height = x1 + pad - x0, y1 + pad - y0
    h = max(longest + 2.0 * pad, 1e-12 * max(width, height, 1.0))
    cap = MAX_CELLS_PER_EDGE * edges.shape[0] + 16
    while (int(width / h) + 1) * (int(height / h) + 1) > cap:
        h *= 1.5
    return x0, y0, h, int(width / h) + 1, int(height / h) + 1


@njit(cache=True)
def _cell_of(value, origin, h, n):
    return min(max(int(math.floor((value - origin) / h)), 0), n - 1)


@njit(cache=True)
def _edge_cells(x, edges, m, pad, x0, y0, h, nx, ny):
    """Cell ranges (i0, i1, j0, j1) that the padded box of edge m covers."""
    ax, ay, bx, by = x[edges[m, 0], 0], x[edges[m, 0], 1], x[edges[m, 1], 0], x[edges[m, 1], 1]
    return (_cell_of(min(ax, bx) - pad, x0, h, nx), _cell_of(max(ax, bx) + pad, x0, h, nx),
            _cell_of(min(ay, by) - pad, y0, h, ny), _cell_of(max(ay, by) + pad, y0, h, ny))


@njit(cache=True)
def _bin_edges(x, edges, pad, x0, y0, h, nx, ny):
    """Edges per grid cell: ``start`` (nx ny + 1,) into ``items`` (edge ids), cell c = i ny + j."""
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for m in range(edges.shape[0]):
        i0, i1, j0, j1 = _edge_cells(x, edges, m, pad, x0, y0, h, nx, ny)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                start[i * ny + j + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    items = np.empty(start[nx * ny], dtype=np.int64)
    fill = start[:-1].copy()
    for m in range(edges.shape[0]):
        i0, i1, j0, j1 = _edge_cells(x, edges, m, pad, x0, y0, h, nx, ny)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                c = i * ny + j
                items[fill[c]] = m
                fill[c] += 1
    return start, items


@njit(cache=True)
def _line_and_distance(x, s, a, b):
    """Signed distance of node s to the line a -> b (outward positive) and to the segment."""
    ex, ey = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1]
    rx, ry = x[s, 0] - x[a, 0], x[s, 1] - x[a, 1]
    length2 = ex * ex + ey * ey
    line = (ey * rx - ex * ry) / math.sqrt(length2)
    t = min(max((rx * ex + ry * ey) / length2, 0.0), 1.0)
    dx, dy = rx - t * ex, ry - t * ey
    return line, math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _steps_apart(loop, position, loop_length, i, j):
    """Boundary steps between nodes i and j along their loop (-1: different loops)."""
    if loop[i] != loop[j]:
        return -1
    d = abs(position[i] - position[j])
    return min(d, loop_length[i] - d)


@njit(cache=True)
def _far_along_boundary(loop, position, loop_length, s, a, b, neighbour_steps):
    for node in (a, b):
        d = _steps_apart(loop, position, loop_length, s, node)
        if d >= 0 and d <= neighbour_steps:
            return False
    return True


@njit(cache=True)
def candidate_pairs(x, reference, nodes, edges, loop, position, loop_length, radius, clearance, behind,
                    neighbour_steps, out):
    """Keys s ne + m of the candidate (node, edge) pairs within ``radius`` of each other at ``x``.

    The grid search of :func:`solver.contact.self_contact.near_pairs` followed by
    :func:`solver.contact.self_contact.candidate_rule` (its NumPy twin): the node s is not an end of
    edge m, its segment distance at ``x`` is at most ``radius``, it is more than
    ``neighbour_steps`` boundary steps from both ends, and at rest (``reference``) it is
    at least ``clearance`` from the edge and not behind the edge's line within ``behind``.

    Parameters
    ----------
    x, reference : ndarray, shape (p, 2)
        Current and reference node positions (mm).
    nodes : ndarray of int, shape (nb,)
    edges : ndarray of int, shape (ne, 2)
    loop, position, loop_length : ndarray of int, shape (p,)
    radius, clearance, behind : float
        mm.
    neighbour_steps : int
    out : ndarray of int, shape (k,)
        Receives the keys (unsorted, no repeats).

    Returns
    -------
    int
        Number of pairs found; if larger than ``out.size`` only the first ones were
        written and the caller must call again with a larger ``out``.
    """
    ne = edges.shape[0]
    x0, y0, h, nx, ny = _grid_frame(x, nodes, edges, radius)
    start, items = _bin_edges(x, edges, radius, x0, y0, h, nx, ny)
    count = 0
    for k in range(nodes.size):
        s = nodes[k]
        c = _cell_of(x[s, 0], x0, h, nx) * ny + _cell_of(x[s, 1], y0, h, ny)
        for q in range(start[c], start[c + 1]):
            m = items[q]
            a, b = edges[m, 0], edges[m, 1]
            if s == a or s == b:
                continue
            _, dist = _line_and_distance(x, s, a, b)
            if dist > radius or not _far_along_boundary(loop, position, loop_length, s, a, b, neighbour_steps):
                continue
            line0, dist0 = _line_and_distance(reference, s, a, b)
            if dist0 < clearance or (line0 < clearance and dist0 < behind):
                continue
            if count < out.size:
                out[count] = s * ne + m
            count += 1
    return count


@njit(cache=True)
def _crossing_depth(x, edges, i, j):
    """Overlap depth of boundary edges i and j (0 where they do not cross); see :func:`crossing_depths`."""
    a0, a1 = edges[i, 0], edges[i, 1]
    b0, b1 = edges[j, 0], edges[j, 1]
    pax, pay, qax, qay = x[a0, 0], x[a0, 1], x[a1, 0], x[a1, 1]
    pbx, pby, qbx, qby = x[b0, 0], x[b0, 1], x[b1, 0], x[b1, 1]
    eax, eay, ebx, eby = qax - pax, qay - pay, qbx - pbx, qby - pby
    la, lb = math.sqrt(eax * eax + eay * eay), math.sqrt(ebx * ebx + eby * eby)
    if la <= 0.0 or lb <= 0.0:
        return 0.0
    # Signed distances (outward normal = e rotated by -90 degrees) of b's ends to a, and back.
    d_b0 = (eay * (pbx - pax) - eax * (pby - pay)) / la
    d_b1 = (eay * (qbx - pax) - eax * (qby - pay)) / la
    d_a0 = (eby * (pax - pbx) - ebx * (pay - pby)) / lb
    d_a1 = (eby * (qax - pbx) - ebx * (qay - pby)) / lb
    if d_b0 * d_b1 >= 0.0 or d_a0 * d_a1 >= 0.0:
        return 0.0
    return min(-min(d_b0, d_b1), -min(d_a0, d_a1))


@njit(cache=True)
def crossing_pairs(x, nodes, edges, tol, out):
    """Pairs of boundary edges (i < j, no shared node) that cross deeper than ``tol``.

    The grid version of :func:`solver.contact.self_contact.boundary_crossings_numpy` (its NumPy
    twin). Two crossing segments have overlapping boxes; each such pair is looked at
    once, in the grid cell holding the lower-left corner of the boxes' overlap.

    Parameters
    ----------
    x : ndarray, shape (p, 2)
        Current node positions (mm), finite.
    nodes : ndarray of int, shape (nb,)
        Boundary nodes.
    edges : ndarray of int, shape (ne, 2)
    tol : float
        mm.
    out : ndarray of int, shape (k, 2)
        Receives the pairs (unsorted).

    Returns
    -------
    int
        Number of crossing pairs; as in :func:`candidate_pairs` if above ``len(out)``.
    """
    x0, y0, h, nx, ny = _grid_frame(x, nodes, edges, 0.0)
    start, items = _bin_edges(x, edges, 0.0, x0, y0, h, nx, ny)
    count = 0
    for c in range(nx * ny):
        for q in range(start[c], start[c + 1]):
            i = items[q]
            ilo_x, ihi_x = min(x[edges[i, 0], 0], x[edges[i, 1], 0]), max(x[edges[i, 0], 0], x[edges[i, 1], 0])
            ilo_y, ihi_y = min(x[edges[i, 0], 1], x[edges[i, 1], 1]), max(x[edges[i, 0], 1], x[edges[i, 1], 1])
            for r in range(q + 1, start[c + 1]):
                j = items[r]
                jlo_x, jhi_x = min(x[edges[j, 0], 0], x[edges[j, 1], 0]), max(x[edges[j, 0], 0], x[edges[j, 1], 0])
                jlo_y, jhi_y = min(x[edges[j, 0], 1], x[edges[j, 1], 1]), max(x[edges[j, 0], 1], x[edges[j, 1], 1])
                lo_x, lo_y = max(ilo_x, jlo_x), max(ilo_y, jlo_y)
                if lo_x > min(ihi_x, jhi_x) or lo_y > min(ihi_y, jhi_y):
                    continue  # the boxes do not overlap
                if _cell_of(lo_x, x0, h, nx) * ny + _cell_of(lo_y, y0, h, ny) != c:
                    continue  # this pair is looked at in another cell
                if (edges[i, 0] == edges[j, 0] or edges[i, 0] == edges[j, 1] or edges[i, 1] == edges[j, 0]
                        or edges[i, 1] == edges[j, 1]):
                    continue
                if _crossing_depth(x, edges, i, j) > tol:
                    if count < out.shape[0]:
                        out[count, 0], out[count, 1] = min(i, j), max(i, j)
                    count += 1
    return count


@njit(cache=True)
def step_fraction(x0, x1, pair_node, pair_edge, edges, eligible, cap):
    """Longest fraction (<= 1) of the straight move x0 -> x1 before an eligible pair goes
    deeper than ``cap`` (mm) behind its edge while projecting onto it at x1.

    The NumPy twin is :func:`solver.contact.self_contact.step_fraction_numpy`; the gaps along
    the move are interpolated linearly between the two ends.
    """
    alpha = 1.0
    for q in range(pair_node.size):
        if not eligible[q]:
            continue
        s, a, b = pair_node[q], edges[pair_edge[q], 0], edges[pair_edge[q], 1]
        g0, _ = _line_and_distance(x0, s, a, b)
        g1, _ = _line_and_distance(x1, s, a, b)
        if not (g0 > -cap and g1 < -cap):
            continue
        ex, ey = x1[b, 0] - x1[a, 0], x1[b, 1] - x1[a, 1]
        xi1 = ((x1[s, 0] - x1[a, 0]) * ex + (x1[s, 1] - x1[a, 1]) * ey) / (ex * ex + ey * ey)
        if xi1 >= 0.0 and xi1 <= 1.0:
            alpha = min(alpha, (g0 + cap) / (g0 - g1))
    return alpha
