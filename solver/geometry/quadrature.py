"""Symmetric quadrature rules on the triangle, in barycentric coordinates.

Every rule here has positive weights and all points strictly inside the
triangle, so it can integrate the mean value shape functions (smooth inside a
cell, not defined on its boundary) and never produces a negative stiffness
contribution. Weights sum to 1: multiply them by the triangle area.

The constants are published data (Strang & Fix 1973; Dunavant 1985, rules 4, 6
and 10; Radon's degree-5 rule in closed form). The 6-, 12- and 25-point values
were refined offline by Gauss-Newton on the symmetric moment equations in
extended precision, starting from the published 15-digit tables, and agree with
them to the last published digit; ``tests/test_quadrature.py`` checks exactness
up to each rule's degree.
"""

from __future__ import annotations

import math

import numpy as np

#: Point counts accepted by :func:`triangle_rule`.
SUPPORTED_RULES = (1, 3, 6, 7, 12, 25)

_SQRT15 = math.sqrt(15.0)

# Each rule is a list of orbits. An orbit is (kind, coordinates, weight):
#   "s1": the centroid,
#   "s3": (a, a, 1 - 2a) and its 3 permutations, coordinates = (a,),
#   "s6": (a, b, 1 - a - b) and its 6 permutations, coordinates = (a, b).
_ORBITS = {
    1: (1, [("s1", (), 1.0)]),
    3: (2, [("s3", (1.0 / 6.0,), 1.0 / 3.0)]),
    6: (4, [
        ("s3", (0.44594849091596489021,), 0.22338158967801147181),
        ("s3", (0.09157621350977074304,), 0.10995174365532187077),
    ]),
    7: (5, [
        ("s1", (), 9.0 / 40.0),
        ("s3", ((6.0 - _SQRT15) / 21.0,), (155.0 - _SQRT15) / 1200.0),
        ("s3", ((6.0 + _SQRT15) / 21.0,), (155.0 + _SQRT15) / 1200.0),
    ]),
    12: (6, [
        ("s3", (0.06308901449150222662,), 0.05084490637020681880),
        ("s3", (0.24928674517091042873,), 0.11678627572637936827),
        ("s6", (0.05314504984481694533, 0.31035245103378439335), 0.08285107561837357082),
    ]),
    25: (10, [
        ("s1", (), 0.09081799038275349678),
        ("s3", (0.48557763338365733663,), 0.03672595775646673305),
        ("s3", (0.10948157548503706371,), 0.04532105943552793698),
        ("s6", (0.14170721941488001461, 0.30793983876412095446), 0.07275791684542008697),
        ("s6", (0.02500353476268640449, 0.24667256063990272708), 0.02832724253105750253),
        ("s6", (0.00954081540029945441, 0.06680325101220027650), 0.00942166696373282660),
    ]),
}


def _orbit_points(kind, coords):
    """Barycentric points of one symmetry orbit, shape (1|3|6, 3)."""
    if kind == "s1":
        return np.full((1, 3), 1.0 / 3.0)
    if kind == "s3":
        (a,) = coords
        b = 1.0 - 2.0 * a
        return np.array([[b, a, a], [a, b, a], [a, a, b]])
    a, b = coords
    c = 1.0 - a - b
    return np.array([[a, b, c], [a, c, b], [b, a, c], [b, c, a], [c, a, b], [c, b, a]])


def _expand(orbits):
    """Expand orbits into read-only (bary (q, 3), weights (q,)) arrays."""
    bary = np.vstack([_orbit_points(kind, coords) for kind, coords, _ in orbits])
    weights = np.concatenate(
        [np.full(len(_orbit_points(kind, coords)), w) for kind, coords, w in orbits]
    )
    bary.setflags(write=False)
    weights.setflags(write=False)
    return bary, weights


_RULES = {n: _expand(orbits) for n, (_, orbits) in _ORBITS.items()}


def _check_supported(npoints):
    if npoints not in _ORBITS:
        raise ValueError(
            f"no triangle rule with {npoints!r} points (supported: {SUPPORTED_RULES})"
        )


def rule_degree(npoints):
    """Polynomial degree integrated exactly by the ``npoints`` rule.

    Parameters
    ----------
    npoints : int
        One of :data:`SUPPORTED_RULES`.

    Returns
    -------
    int
        The largest total degree d such that every polynomial of degree <= d is
        integrated exactly.

    Examples
    --------
    >>> rule_degree(25)
    10
    """
    _check_supported(npoints)
    return _ORBITS[npoints][0]


def triangle_rule(npoints):
    """Symmetric positive-weight quadrature rule on a triangle.

    Parameters
    ----------
    npoints : int
        Number of points, one of :data:`SUPPORTED_RULES`: 1 (centroid, degree 1),
        3 (degree 2), 6 (degree 4), 7 (degree 5), 12 (degree 6), 25 (degree 10).

    Returns
    -------
    bary : ndarray, shape (npoints, 3)
        Barycentric coordinates of the points, each row positive and summing to 1.
        A point of the triangle (P0, P1, P2) is ``bary @ [P0, P1, P2]``.
    weights : ndarray, shape (npoints,)
        Positive weights summing to 1; multiply by the triangle area (mm^2) to
        integrate. Both arrays are read-only and shared between calls.

    Raises
    ------
    ValueError
        If ``npoints`` is not supported.

    Examples
    --------
    >>> bary, w = triangle_rule(7)
    >>> bary.shape, round(float(w.sum()), 15)
    ((7, 3), 1.0)
    """
    _check_supported(npoints)
    return _RULES[npoints]
