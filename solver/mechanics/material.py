"""Constitutive laws at quadrature points (readable NumPy; the numba kernel mirrors them).

Compressible neo-Hookean, plane strain (F33 = 1), in the Bonet–Wood form

    W(F) = mu/2 (I1 - 3) - mu ln J + lam/2 (ln J)^2,   I1 = tr(F^T F) + 1,  J = det F,

with first Piola–Kirchhoff stress P = mu F + (lam ln J - mu) F^-T and tangent
A_iJkL = mu d_ik d_JL + lam Finv_Ji Finv_Lk + (mu - lam ln J) Finv_Jk Finv_Li.
Its small-strain limit is isotropic linear elasticity with the same Lame constants,
which :func:`linear_elastic` implements for ``geometric_nonlinearity: false``.
"""

from __future__ import annotations

import numpy as np


def lame(E, nu):
    """Lame constants ``(mu, lam)`` (MPa) from Young's modulus E (MPa) and Poisson's ratio nu."""
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


def neo_hookean(F, mu, lam):
    """Energy density, stress and tangent of the plane-strain neo-Hookean law.

    Parameters
    ----------
    F : ndarray, shape (..., 2, 2)
        In-plane deformation gradient; J = det F must be positive.
    mu, lam : float
        Lame constants (MPa).

    Returns
    -------
    W : ndarray, shape (...)
        Strain energy per reference volume (MPa = N mm / mm^3).
    P : ndarray, shape (..., 2, 2)
        First Piola–Kirchhoff stress (MPa).
    A : ndarray, shape (..., 2, 2, 2, 2)
        dP_iJ / dF_kL (MPa).
    """
    J = np.linalg.det(F)
    lnJ = np.log(J)
    Finv = np.linalg.inv(F)
    FinvT = np.swapaxes(Finv, -1, -2)
    I1 = np.einsum("...ij,...ij", F, F) + 1.0
    W = 0.5 * mu * (I1 - 3.0) - mu * lnJ + 0.5 * lam * lnJ**2
    P = mu * F + (lam * lnJ - mu)[..., None, None] * FinvT
    eye = np.eye(2)
    A = (
        mu * np.einsum("ik,JL->iJkL", eye, eye)
        + lam * np.einsum("...Ji,...Lk->...iJkL", Finv, Finv)
        + (mu - lam * lnJ)[..., None, None, None, None] * np.einsum("...Jk,...Li->...iJkL", Finv, Finv)
    )
    return W, P, A


def linear_elastic(F, mu, lam):
    """Small-strain isotropic elasticity in the same interface as :func:`neo_hookean`.

    The strain is eps = sym(F - I); the "stress" is the Cauchy = Piola stress of
    linear theory and the tangent is constant.
    """
    eye = np.eye(2)
    H = F - eye
    eps = 0.5 * (H + np.swapaxes(H, -1, -2))
    tr = np.trace(eps, axis1=-2, axis2=-1)
    W = 0.5 * lam * tr**2 + mu * np.einsum("...ij,...ij", eps, eps)
    P = lam * tr[..., None, None] * eye + 2.0 * mu * eps
    A0 = lam * np.einsum("iJ,kL->iJkL", eye, eye) + mu * (
        np.einsum("ik,JL->iJkL", eye, eye) + np.einsum("iL,Jk->iJkL", eye, eye)
    )
    A = np.broadcast_to(A0, F.shape[:-2] + (2, 2, 2, 2)).copy()
    return W, P, A
