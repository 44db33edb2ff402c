"""Triangle rules: exactness up to the stated degree and not beyond, positivity."""

from fractions import Fraction
from math import comb, factorial

import numpy as np
import pytest

from solver.geometry.quadrature import SUPPORTED_RULES, rule_degree, triangle_rule

# A non-trivial triangle (not right-angled, not symmetric, away from the origin
# so that every monomial integral is positive and a relative error is meaningful).
TRIANGLE = [(Fraction(3, 10), Fraction(1, 10)), (Fraction(21, 10), Fraction(2, 5)),
            (Fraction(7, 10), Fraction(19, 10))]


def _bary_moment(alpha):
    """Exact mean of l0^a0 l1^a1 l2^a2 over a triangle: 2 a0! a1! a2! / (|a| + 2)!."""
    num = 2 * factorial(alpha[0]) * factorial(alpha[1]) * factorial(alpha[2])
    return Fraction(num, factorial(sum(alpha) + 2))


def _linear_powers(coeffs, power):
    """Expand (c0 l0 + c1 l1 + c2 l2)^power into {(a0, a1, a2): coefficient}."""
    terms = {}
    for a0 in range(power + 1):
        for a1 in range(power + 1 - a0):
            a2 = power - a0 - a1
            multinomial = comb(power, a0) * comb(power - a0, a1)
            terms[(a0, a1, a2)] = multinomial * coeffs[0] ** a0 * coeffs[1] ** a1 * coeffs[2] ** a2
    return terms


def exact_monomial_integral(a, b):
    """Exact (rational) integral of x^a y^b over TRIANGLE."""
    xs = [p[0] for p in TRIANGLE]
    ys = [p[1] for p in TRIANGLE]
    area = abs((xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])) / 2
    total = Fraction(0)
    for ax, cx in _linear_powers(xs, a).items():
        for ay, cy in _linear_powers(ys, b).items():
            alpha = tuple(i + j for i, j in zip(ax, ay))
            total += cx * cy * _bary_moment(alpha)
    return area * total


def quadrature_integral(npoints, a, b):
    bary, weights = triangle_rule(npoints)
    vertices = np.array(TRIANGLE, dtype=float)
    x = bary @ vertices
    e1, e2 = vertices[1] - vertices[0], vertices[2] - vertices[0]
    area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])
    return area * np.sum(weights * x[:, 0] ** a * x[:, 1] ** b)


def relative_errors(npoints, degree):
    errors = []
    for a in range(degree + 1):
        b = degree - a
        exact = float(exact_monomial_integral(a, b))
        errors.append(abs(quadrature_integral(npoints, a, b) - exact) / abs(exact))
    return np.array(errors)


@pytest.mark.parametrize("npoints", SUPPORTED_RULES)
def test_exact_up_to_degree(npoints):
    # Every monomial x^a y^b with a + b <= degree, to 1e-13 relative.
    for degree in range(rule_degree(npoints) + 1):
        assert relative_errors(npoints, degree).max() < 1e-13, degree


@pytest.mark.parametrize("npoints", SUPPORTED_RULES)
def test_not_exact_beyond_degree(npoints):
    # The stated degree is the true one: at least one monomial of degree + 1 fails.
    assert relative_errors(npoints, rule_degree(npoints) + 1).max() > 1e-10


@pytest.mark.parametrize("npoints", SUPPORTED_RULES)
def test_shapes_positivity_and_unit_sum(npoints):
    bary, weights = triangle_rule(npoints)
    assert bary.shape == (npoints, 3) and weights.shape == (npoints,)
    assert np.all(weights > 0)
    assert np.all(bary > 0) and np.all(bary < 1)  # strictly inside
    assert abs(weights.sum() - 1.0) < 1e-15
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, rtol=0, atol=1e-15)


@pytest.mark.parametrize("npoints", SUPPORTED_RULES)
def test_points_distinct(npoints):
    # An orbit typed with a wrong coordinate could collapse onto another one.
    bary, _ = triangle_rule(npoints)
    gaps = np.linalg.norm(bary[:, None, :] - bary[None, :, :], axis=-1)
    assert np.min(gaps + np.eye(npoints)) > 1e-3


def test_rules_are_read_only():
    bary, weights = triangle_rule(3)
    with pytest.raises(ValueError):
        weights[0] = 0.0
    with pytest.raises(ValueError):
        bary[0, 0] = 0.0


@pytest.mark.parametrize("npoints", [0, 2, 4, 13, "3"])
def test_unsupported_rule_raises(npoints):
    with pytest.raises(ValueError, match="supported"):
        triangle_rule(npoints)
    with pytest.raises(ValueError, match="supported"):
        rule_degree(npoints)
