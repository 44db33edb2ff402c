"""Mean value coordinates: reproduction properties, gradients, nodal limits."""

import numpy as np
import pytest

from solver.geometry.elements import regular_hexagon
from solver.geometry.mvc import mvc, mvc_batch, mvc_batch_numpy

POLYGONS = {
    "regular": regular_hexagon(),
    # One reflex vertex at (1, 1.2).
    "concave": np.array([(0, 0), (2, 0), (2.2, 1), (2, 2), (1, 1.2), (0, 2)], float),
    # Reflex vertex at (0.5, 0.5); the vertex mean lies outside the kernel.
    "L-shape": np.array([(0, 0), (2, 0), (2, 0.5), (0.5, 0.5), (0.5, 2), (0, 2)], float),
    # One reflex vertex at (1, 0.8).
    "arrow": np.array([(0, 0), (1, 0.8), (2, 0), (2, 2), (1, 2.8), (0, 2)], float),
    # Not star-shaped (empty kernel): a U with thin arms.
    "U-shape": np.array([(0, 0), (3, 0), (3, 3), (2.8, 0.2), (0.2, 0.2), (0, 3)], float),
}


def inside(polygon, x):
    """Even-odd point-in-polygon test, (q, 2) -> (q,) bool."""
    result = np.zeros(len(x), dtype=bool)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        crosses = (a[1] > x[:, 1]) != (b[1] > x[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[0] + (x[:, 1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        result ^= crosses & (x[:, 0] < x_cross)
    return result


def boundary_distance(polygon, x):
    """Distance from points (q, 2) to the polygon boundary, (q,)."""
    distance = np.full(len(x), np.inf)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        edge = b - a
        s = np.clip((x - a) @ edge / (edge @ edge), 0.0, 1.0)
        distance = np.minimum(distance, np.linalg.norm(x - a - s[:, None] * edge, axis=1))
    return distance


def interior_points(polygon, count=400, margin=0.01, seed=0):
    """Seeded random points inside, at least margin * diameter from the boundary."""
    rng = np.random.default_rng(seed)
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    diameter = np.linalg.norm(hi - lo)
    x = rng.uniform(lo, hi, size=(20 * count, 2))
    keep = inside(polygon, x) & (boundary_distance(polygon, x) > margin * diameter)
    return x[keep][:count]


@pytest.fixture(params=list(POLYGONS), ids=list(POLYGONS))
def case(request):
    polygon = POLYGONS[request.param]
    x = interior_points(polygon)
    assert len(x) == 400
    N, dN = mvc(polygon, x)
    return polygon, x, N, dN


def test_partition_of_unity(case):
    _, _, N, _ = case
    assert np.abs(N.sum(axis=1) - 1.0).max() < 1e-14


def test_linear_precision(case):
    polygon, x, N, _ = case
    assert np.abs(N @ polygon - x).max() < 1e-13


def test_gradients_reproduce_identity(case):
    # sum_i v_i (x) grad N_i = I, and sum_i grad N_i = 0 (gradient of unity).
    polygon, _, _, dN = case
    identity = np.einsum("ia,qib->qab", polygon, dN)
    assert np.abs(identity - np.eye(2)).max() < 1e-12
    assert np.abs(dN.sum(axis=1)).max() < 1e-12


def test_gradient_matches_central_differences(case):
    polygon, x, _, dN = case
    h = 1e-6  # truncation ~h^2 |N'''|, round-off ~1e-16 / h: both far below 1e-7
    fd = np.empty_like(dN)
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        fd[..., axis] = (mvc(polygon, x + step)[0] - mvc(polygon, x - step)[0]) / (2 * h)
    scale = np.abs(dN).max(axis=(1, 2), keepdims=True)
    assert (np.abs(fd - dN) / scale).max() < 1e-7


def test_concave_cells_have_negative_coordinates():
    # The signed (Hormann-Floater) form is really in use: behind a reflex vertex
    # some coordinates go negative, which the unsigned Floater form cannot give.
    for name in ("concave", "L-shape", "U-shape"):
        polygon = POLYGONS[name]
        N, _ = mvc(polygon, interior_points(polygon))
        assert N.min() < -1e-3, name


@pytest.mark.parametrize("name", list(POLYGONS))
def test_kronecker_delta_at_vertices(name):
    polygon = POLYGONS[name]
    n = len(polygon)
    edges = np.roll(polygon, -1, axis=0) - polygon
    inward = np.column_stack([-edges[:, 1], edges[:, 0]])  # left normals of a CCW polygon
    inward /= np.linalg.norm(inward, axis=1)[:, None]
    # The bisector of the two inward edge normals at a vertex points into the
    # polygon at convex and reflex vertices alike.
    direction = inward + np.roll(inward, 1, axis=0)
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    size = np.ptp(polygon, axis=0).max()
    errors = []
    for distance in (1e-3, 1e-6, 1e-9):
        x = polygon + distance * size * direction
        assert inside(polygon, x).all()
        N, _ = mvc(polygon, x)
        errors.append(np.abs(N - np.eye(n)).max())
    # N_i is Lipschitz up to the vertex, so the error falls linearly with the
    # distance: |N - delta| <= C * distance / size, C = 100 (60 is the worst here,
    # at the U-shape's reflex vertices).
    assert errors[1] < 1e-4 and errors[2] < 1e-7, errors
    assert errors[2] < 2e-3 * errors[1], errors


def test_triangle_gives_barycentric_coordinates():
    # On a triangle every generalised barycentric coordinate is the ordinary
    # one: an independent check of values and (constant) gradients.
    triangle = np.array([[0.3, 0.1], [2.1, 0.4], [0.7, 1.9]])
    x = interior_points(triangle, count=50)
    N, dN = mvc(triangle, x)
    T = np.column_stack([triangle[0] - triangle[2], triangle[1] - triangle[2]])
    lam01 = np.linalg.solve(T, (x - triangle[2]).T).T
    expected = np.column_stack([lam01, 1.0 - lam01.sum(axis=1)])
    np.testing.assert_allclose(N, expected, rtol=0, atol=1e-14)
    grad01 = np.linalg.inv(T)  # rows: gradients of lambda_0, lambda_1
    expected_grad = np.vstack([grad01, -grad01.sum(axis=0)])
    np.testing.assert_allclose(dN, np.broadcast_to(expected_grad, dN.shape), rtol=0, atol=1e-12)


def test_regular_hexagon_centre_is_symmetric():
    N, dN = mvc(regular_hexagon(2.0, (5.0, -3.0)), [[5.0, -3.0]])
    np.testing.assert_allclose(N, 1.0 / 6.0, rtol=0, atol=1e-15)
    # grad N_i at the centre points towards vertex i by symmetry, with
    # |grad N_i| = 1 / (3 R) from sum_i v_i (x) grad N_i = I.
    offsets = regular_hexagon(2.0) / 2.0
    np.testing.assert_allclose(dN[0], offsets / 6.0, rtol=0, atol=1e-15)


def test_orientation_and_translation_invariance():
    polygon = POLYGONS["arrow"]
    x = interior_points(polygon, count=30)
    N, dN = mvc(polygon, x)
    N_cw, dN_cw = mvc(polygon[::-1], x)  # clockwise: same coordinates, reordered
    np.testing.assert_allclose(N_cw[:, ::-1], N, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dN_cw[:, ::-1], dN, rtol=0, atol=1e-12)
    shift = np.array([40.0, 30.0])
    N_far, dN_far = mvc(polygon + shift, x + shift)
    np.testing.assert_allclose(N_far, N, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dN_far, dN, rtol=0, atol=1e-10)


def test_compiled_kernel_matches_numpy_twin():
    polygons = np.stack([POLYGONS[name] for name in ("concave", "L-shape", "arrow", "U-shape")])
    # Include points close to the boundary, where the branches of the
    # half-angle formula and the round-off matter most.
    points = np.stack([interior_points(p, count=200, margin=1e-4, seed=3) for p in polygons])
    N, dN = mvc_batch(polygons, points)
    N_ref, dN_ref = mvc_batch_numpy(polygons, points)
    np.testing.assert_allclose(N, N_ref, rtol=0, atol=1e-13)
    # The two evaluate in different orders; 1e-4 from an edge the gradient is
    # conditioned like eps * size / distance ~ 1e-12, hence the tolerance.
    scale = np.abs(dN_ref).max(axis=(2, 3), keepdims=True)
    assert (np.abs(dN - dN_ref) / scale).max() < 1e-11


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="polygon"):
        mvc([[0, 0], [1, 0]], [[0.2, 0.2]])
    with pytest.raises(ValueError, match="points"):
        mvc(POLYGONS["regular"], [0.0, 0.0])
