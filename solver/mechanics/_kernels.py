"""Numba kernels of the element loop (private).

:func:`element_forces` (with :func:`constant_parts`, the part of the element that does
not depend on the deformation, made once per analysis) has a plain NumPy twin in
:mod:`solver.mechanics.assembly` that the tests compare against. Kernels allocate nothing per
quadrature point and flag inadmissible states (J <= 0 or non-finite) instead of raising.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent=True, constant=None, stop_at_bad=False):
    """Energy, residual and tangent of every cell.

    ``constant`` is :func:`constant_parts` of the same cells, computed here when not
    given: it never changes during an analysis, so callers that evaluate many states
    pass it in (``System.constant_parts``).

    Parameters
    ----------
    u_e : ndarray, shape (c, 12)
        Cell displacements, dof order (node 0 x, node 0 y, node 1 x, ...), mm.
    dNdX : ndarray, shape (c, q, 6, 2)
        Reference shape-function gradients (1/mm).
    weights : ndarray, shape (c, q)
        Quadrature weights times thickness (mm^3).
    mu, lam : float
        Lame constants (MPa).
    nonlinear : bool
        Neo-Hookean finite strain if True, else linear elasticity.
    with_tangent : bool
        False skips the tangent (most of the work); ``k`` is then all zeros.
    stop_at_bad : bool
        Return at the first bad cell: ``bad`` then flags that cell only and the other
        outputs are incomplete. For callers that only need to know whether the state
        is admissible (a line-search trial that inverts an element is discarded).

    Returns
    -------
    energy : ndarray (c,)   strain energy (N mm)
    r : ndarray (c, 12)     internal force (N)
    k : ndarray (c, 144)    tangent, row-major 12 x 12 (N/mm)
    bad : ndarray of bool (c,)  J <= 0 or non-finite somewhere in the cell
    """
    if constant is None:
        constant = constant_parts(dNdX, weights, mu) if nonlinear else _NO_CONSTANT
    gram, force = constant
    return _element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent, gram, force, stop_at_bad)


_NO_CONSTANT = (np.zeros((0, 36)), np.zeros((0, 12)))


@njit(cache=True, nogil=True)
def constant_parts(dNdX, weights, mu):
    """The parts of the neo-Hookean force and tangent that do not depend on the deformation.

    With P = mu F + (lam ln J - mu) F^-T and the spatial gradients h_a = F^-T dN_a:

        r_(ai) = mu int dN_ai + sum_b G_ab u_bi + int (lam ln J - mu) h_ai
        K_(ai)(bk) = G_ab delta_ik + int [lam h_ai h_bk + (mu - lam ln J) h_ak h_bi]

    with the Gram matrix G_ab = mu int dN_a . dN_b of the reference gradients.

    Returns
    -------
    gram : ndarray, shape (c, 36)
        G row-major 6 x 6 per cell (N/mm).
    force : ndarray, shape (c, 12)
        mu int dN_ai per cell (N).
    """
    ncell, nq = weights.shape
    gram = np.zeros((ncell, 36))
    force = np.zeros((ncell, 12))
    for c in range(ncell):
        for q in range(nq):
            w = weights[c, q] * mu
            if w == 0.0:
                continue
            for a in range(6):
                ax, ay = dNdX[c, q, a, 0], dNdX[c, q, a, 1]
                force[c, 2 * a] += w * ax
                force[c, 2 * a + 1] += w * ay
                for b in range(6):
                    gram[c, 6 * a + b] += w * (ax * dNdX[c, q, b, 0] + ay * dNdX[c, q, b, 1])
    return gram, force


@njit(cache=True, nogil=True, fastmath=False)
def _element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent, gram, force, stop_at_bad):
    """:func:`element_forces` with its constant parts given."""
    ncell, nq = weights.shape
    energy = np.zeros(ncell)
    r = np.zeros((ncell, 12))
    k = np.zeros((ncell, 144) if with_tangent else (ncell, 0))
    bad = np.zeros(ncell, dtype=np.bool_)
    P = np.empty((2, 2))
    A = np.empty((2, 2, 2, 2))
    T = np.empty((12, 2, 2))
    h = np.empty(12)  # spatial shape-function gradients F^-T dN_a of one point, (a, i)
    kc = np.zeros(144)  # the deformation-dependent tangent of one cell
    for c in range(ncell):
        for q in range(nq):
            w = weights[c, q]
            if w == 0.0:
                continue
            f00, f01, f10, f11 = 1.0, 0.0, 0.0, 1.0
            for a in range(6):
                gx = dNdX[c, q, a, 0]
                gy = dNdX[c, q, a, 1]
                ux = u_e[c, 2 * a]
                uy = u_e[c, 2 * a + 1]
                f00 += ux * gx
                f01 += ux * gy
                f10 += uy * gx
                f11 += uy * gy
            if nonlinear:
                J = f00 * f11 - f01 * f10
                if not (J > 0.0) or not math.isfinite(J):
                    bad[c] = True
                    break
                lnJ = math.log(J)
                # F^-1 = [[i00, i01], [i10, i11]]
                i00, i01, i10, i11 = f11 / J, -f01 / J, -f10 / J, f00 / J
                I1 = f00 * f00 + f01 * f01 + f10 * f10 + f11 * f11 + 1.0
                W = 0.5 * mu * (I1 - 3.0) - mu * lnJ + 0.5 * lam * lnJ * lnJ
                s = lam * lnJ - mu  # P = mu F + s F^-T
            else:
                e00 = f00 - 1.0
                e11 = f11 - 1.0
                e01 = 0.5 * (f01 + f10)
                tr = e00 + e11
                W = 0.5 * lam * tr * tr + mu * (e00 * e00 + e11 * e11 + 2.0 * e01 * e01)
                P[0, 0] = lam * tr + 2.0 * mu * e00
                P[1, 1] = lam * tr + 2.0 * mu * e11
                P[0, 1] = 2.0 * mu * e01
                P[1, 0] = 2.0 * mu * e01
                if with_tangent:
                    for i in range(2):
                        for Jc in range(2):
                            for kk in range(2):
                                for L in range(2):
                                    v = 0.0
                                    if i == Jc and kk == L:
                                        v += lam
                                    if i == kk and Jc == L:
                                        v += mu
                                    if i == L and Jc == kk:
                                        v += mu
                                    A[i, Jc, kk, L] = v
            if not math.isfinite(W):
                bad[c] = True
                break
            energy[c] += w * W
            if nonlinear:  # the deformation-dependent part; the rest is in gram and force
                ws = w * s
                for a in range(6):
                    gx = dNdX[c, q, a, 0]
                    gy = dNdX[c, q, a, 1]
                    h[2 * a] = i00 * gx + i10 * gy
                    h[2 * a + 1] = i01 * gx + i11 * gy
                    r[c, 2 * a] += ws * h[2 * a]
                    r[c, 2 * a + 1] += ws * h[2 * a + 1]
                if with_tangent:
                    _add_deformed_tangent(kc, h, w * lam, -ws)
                continue
            # r_(a,i) = w P_iJ dN_aJ
            for a in range(6):
                gx = dNdX[c, q, a, 0]
                gy = dNdX[c, q, a, 1]
                for i in range(2):
                    r[c, 2 * a + i] += w * (P[i, 0] * gx + P[i, 1] * gy)
            if not with_tangent:
                continue
            # T_(a,i),kL = w sum_J dN_aJ A_iJkL
            for a in range(6):
                gx = dNdX[c, q, a, 0]
                gy = dNdX[c, q, a, 1]
                for i in range(2):
                    for kk in range(2):
                        for L in range(2):
                            T[2 * a + i, kk, L] = w * (A[i, 0, kk, L] * gx + A[i, 1, kk, L] * gy)
            # The tangent is symmetric (A_iJkL = A_kLiJ for a hyperelastic law): the upper
            # triangle only, mirrored once per cell below.
            for row in range(12):
                for col in range(row, 12):
                    b = col // 2
                    kk = col - 2 * b
                    k[c, row * 12 + col] += T[row, kk, 0] * dNdX[c, q, b, 0] + T[row, kk, 1] * dNdX[c, q, b, 1]
        if stop_at_bad and bad[c]:
            return energy, r, k, bad
        if nonlinear and not bad[c]:
            for a in range(6):
                for i in range(2):
                    v = force[c, 2 * a + i]
                    for b in range(6):
                        v += gram[c, 6 * a + b] * u_e[c, 2 * b + i]
                    r[c, 2 * a + i] += v
        if with_tangent and nonlinear:
            for row in range(12):
                for col in range(row, 12):
                    v = kc[row * 12 + col]
                    if (row - col) % 2 == 0:
                        v += gram[c, 6 * (row // 2) + col // 2]
                    k[c, row * 12 + col] = v
                    k[c, col * 12 + row] = v
            kc[:] = 0.0
        elif with_tangent:
            for row in range(12):
                for col in range(row + 1, 12):
                    k[c, col * 12 + row] = k[c, row * 12 + col]
    return energy, r, k, bad


@njit(cache=True, nogil=True, inline="always")
def _add_deformed_tangent(kc, h, alpha, beta):
    """kc_(ai)(bk) += alpha h_ai h_bk + beta h_ak h_bi on the upper triangle (b >= a).

    The 2 x 2 block (a, b) is alpha h_a h_b^T plus beta times its transpose: 16 flops a
    block, about 340 a point, where contracting the fourth-order tensor took about 700.
    """
    ab = alpha + beta
    for a in range(6):
        ha0 = h[2 * a]
        ha1 = h[2 * a + 1]
        r0 = 24 * a  # row 2a
        r1 = r0 + 12  # row 2a + 1
        for b in range(a, 6):
            hb0 = h[2 * b]
            hb1 = h[2 * b + 1]
            x01 = ha0 * hb1
            x10 = ha1 * hb0
            kc[r0 + 2 * b] += ab * (ha0 * hb0)
            kc[r0 + 2 * b + 1] += alpha * x01 + beta * x10
            kc[r1 + 2 * b] += alpha * x10 + beta * x01
            kc[r1 + 2 * b + 1] += ab * (ha1 * hb1)


@njit(cache=True, nogil=True)
def scatter_add(target, index, values):
    """``target[index[i]] += values[i]`` for every ``index[i] >= 0`` (flattened inputs)."""
    for i in range(index.size):
        j = index[i]
        if j >= 0:
            target[j] += values[i]
