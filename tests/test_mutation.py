"""Design space (bounds, vector form, initial design) and the mutation operator."""

import math

import numpy as np
import pytest

from campaign.search.design_space import DesignSpace
from campaign.search.mutation import MutationSettings, mutate
from solver.inputs.design import Design
from solver.inputs.errors import InputError

PAPER_BOX = (0.0, 43.30, -0.25, 37.75)


@pytest.fixture
def space():
    return DesignSpace(PAPER_BOX)


def random_design(space, rng):
    lo, hi = space.vector_bounds()
    v = lo + (hi - lo) * rng.random(len(lo))
    d = space.clip(DesignSpace.from_vector(v))
    return d


def assert_inside(space, d):
    lo, hi = space.vector_bounds(len(d.masks))
    v = DesignSpace.to_vector(d)
    assert np.all(v >= lo) and np.all(v <= hi)
    assert set(np.unique(d.masks[:, 3])) <= {0.0, 1.0}


# -- design space -------------------------------------------------------------------


def test_vector_round_trip(space):
    d = space.initial_design()
    v = DesignSpace.to_vector(d)
    assert v.shape == (5 * 80 + 1,)
    back = DesignSpace.from_vector(v)
    assert np.array_equal(back.masks, d.masks) and back.load == d.load
    assert np.array_equal(v[5:10], d.masks[1]) and v[-1] == d.load
    with pytest.raises(ValueError):
        DesignSpace.from_vector(np.zeros(7))


def test_clip(space):
    d = Design([[-5, 50, 9, 0.7, 0.9], [10, 10, 0.0, 0.2, -0.1]], 3000)
    c = space.clip(d)
    assert np.array_equal(c.masks, [[0, 37.75, 6, 1, 0.5], [10, 10, 0.1, 0, 0]])
    assert c.load == 2000


def test_initial_design_keeps_anchor_points_clear(space):
    port = np.array([[21.65, -0.25]])
    d = space.initial_design(keep_clear=port, clearance=2.5)
    gap = np.linalg.norm(d.masks[:, :2] - port, axis=1) - d.masks[:, 2]
    shrunk = d.masks[:, 2] < space.initial_design().masks[:, 2]
    assert shrunk.any()
    # every mask either keeps 2.5 mm of material around the port or is at r_min
    assert np.all((gap >= 2.5 - 1e-12) | (d.masks[:, 2] == space.radius[0]))


def test_initial_design_rule(space):
    d = space.initial_design()
    assert d.masks.shape == (80, 5)
    assert_inside(space, d)
    px, py = space.pitch
    r = d.masks[0, 2]
    # paper region: the 1.2 mm ligament rule governs (r_fill would be 2.14 mm)
    assert r == pytest.approx((min(px, py) - 1.2) / 2)
    r_fill = math.sqrt(0.7 * 43.3 * 38.0 / (80 * math.pi))
    assert r_fill == pytest.approx(2.14, abs=0.01) and r < r_fill
    # uniform grid, x fastest, centred in the grid cells
    assert np.allclose(d.masks[:10, 1], -0.25 + py / 2) and np.allclose(np.diff(d.masks[:10, 0]), px)
    assert np.all(d.masks[:, 3] == 0) and np.all(d.masks[:, 4] == 0.25) and d.load == 500.0
    # without the ligament cap the radius aims at V*: disc-area solid fraction == V*
    r_free = space.initial_radius(0.30, min_ligament=0.0)
    assert 1 - 80 * math.pi * r_free**2 / (43.3 * 38.0) == pytest.approx(0.30)
    assert space.initial_design(radius=3.0, load=-100).masks[0, 2] == 3.0


def test_box_comes_from_the_caller():
    small = DesignSpace((0, 10, 0, 5), grid=(2, 1))
    d = small.initial_design()
    assert np.allclose(d.masks[:, :2], [[2.5, 2.5], [7.5, 2.5]])


def test_from_mapping_and_errors():
    s = DesignSpace.from_mapping({"grid": [4, 3], "radius": [0.2, 3], "load": [-100, 100]}, PAPER_BOX)
    assert s.grid == (4, 3) and s.radius == (0.2, 3.0) and s.load == (-100.0, 100.0)
    for bad, field in [
        ({"grid": [0, 3]}, "design_space.grid"),
        ({"grid": [4.5, 3]}, "design_space.grid"),
        ({"radius": [3, 1]}, "design_space.radius"),
        ({"factor": [0, 1.5]}, "design_space.factor"),
        ({"load": [0, float("inf")]}, "design_space.load"),
        ({"masks": 3}, "design_space.masks"),
    ]:
        with pytest.raises(InputError) as err:
            DesignSpace.from_mapping(bad, PAPER_BOX)
        assert err.value.field == field


def test_initial_design_from_mapping(space, tmp_path):
    d = space.initial_design_from_mapping({"radius": 1.0, "s": 1, "f": 0.3, "load": -250})
    assert np.all(d.masks[:, 2] == 1.0) and np.all(d.masks[:, 3] == 1) and d.load == -250
    f = tmp_path / "d.yaml"
    f.write_text("masks: [[1, 2, 1.5, 1, 0.4]]\nload: 120\n")
    assert space.initial_design_from_mapping({"file": "d.yaml"}, base_dir=str(tmp_path)).load == 120
    f.write_text("masks: [[1, 2, 7.5, 1, 0.4]]\nload: 120\n")
    with pytest.raises(InputError, match="outside"):
        space.initial_design_from_mapping({"file": str(f)})
    for bad in ({"radius": 9.0}, {"s": 0.5}, {"load": 1e5}, {"colour": 1}, {"file": "x", "radius": 1}):
        with pytest.raises(InputError):
            space.initial_design_from_mapping(bad)


def test_perturbed_design_is_deterministic_and_inside(space):
    base = space.initial_design()
    a = space.perturbed_design(base, np.random.default_rng(7))
    b = space.perturbed_design(base, np.random.default_rng(7))
    assert np.array_equal(a.masks, b.masks) and a.load == b.load
    assert_inside(space, a)
    assert np.all(a.masks[:, 2] <= base.masks[:, 2]) and not np.array_equal(a.masks, base.masks)


# -- mutation -----------------------------------------------------------------------


def test_step_sizes(space):
    cols, load = MutationSettings(mode="paper").column_steps(space)
    assert np.all(cols == 6.0) and load == 6.0
    cols, load = MutationSettings().column_steps(space)
    assert np.allclose(cols, [0.25 * 43.3, 0.25 * 38.0, 0.25 * 5.9, 1.0, 0.25]) and load == 1000.0
    assert MutationSettings().step_vector(space, 3).shape == (16,)


@pytest.mark.parametrize("mode", ["paper", "scaled"])
def test_bounds_always_respected(space, mode):
    rng = np.random.default_rng(1)
    st = MutationSettings(mode=mode, probability=0.5)  # many moves per draw, many hit the bounds
    d = random_design(space, rng)
    for _ in range(400):
        d = mutate(d, space, rng, st)
        assert_inside(space, d)
    # starting exactly on the bounds
    lo, hi = space.vector_bounds()
    for v in (lo, hi):
        for _ in range(50):
            assert_inside(space, mutate(DesignSpace.from_vector(v), space, rng, st))


def test_empirical_mutation_rate(space):
    """Each continuous variable changes with probability p (binomial, within 4 sigma)."""
    p, n = 0.08, 2000
    v_mid = np.mean(space.vector_bounds(), axis=0)  # moves from mid-range never clip back
    v_mid[3:-1:5] = 0.0  # s = 0
    mid = DesignSpace.from_vector(v_mid)
    rng = np.random.default_rng(2)
    v0 = DesignSpace.to_vector(mid)
    changed = np.zeros(len(v0))
    for _ in range(n):
        changed += DesignSpace.to_vector(mutate(mid, space, rng, MutationSettings(probability=p))) != v0
    continuous = np.ones(len(v0), bool)
    continuous[3:-1:5] = False  # the s column is binary
    sigma = math.sqrt(n * p * (1 - p))
    assert np.all(np.abs(changed[continuous] - n * p) < 4.5 * sigma)
    total = changed[continuous].sum()
    m = continuous.sum() * n
    assert abs(total - m * p) < 4 * math.sqrt(m * p * (1 - p))
    # s flips when selected and c >= 0.5 in the raising direction: rate p / 4 (scaled, step 1)
    flips = changed[~continuous].sum()
    ms = (~continuous).sum() * n
    assert abs(flips - ms * p / 4) < 4 * math.sqrt(ms * p / 4 * (1 - p / 4))


@pytest.mark.parametrize("mode", ["paper", "scaled"])
def test_s_stays_binary(space, mode):
    rng = np.random.default_rng(3)
    d = space.initial_design(s=1)
    seen = set()
    for _ in range(300):
        d = mutate(d, space, rng, MutationSettings(mode=mode))
        vals = set(np.unique(d.masks[:, 3]))
        assert vals <= {0.0, 1.0}
        seen |= vals
    assert seen == {0.0, 1.0}


def test_same_generator_seed_same_mutation(space):
    d = space.initial_design()
    a = mutate(d, space, np.random.default_rng(11))
    b = mutate(d, space, np.random.default_rng(11))
    c = mutate(d, space, np.random.default_rng(12))
    assert np.array_equal(a.masks, b.masks) and a.load == b.load
    assert not np.array_equal(a.masks, c.masks)


def test_zero_probability_is_identity(space):
    d = space.initial_design()
    out = mutate(d, space, np.random.default_rng(0), MutationSettings(probability=0.0))
    assert np.array_equal(out.masks, d.masks) and out.load == d.load


def test_settings_from_mapping():
    assert MutationSettings.from_mapping("paper").mode == "paper"
    assert MutationSettings.from_mapping(None) == MutationSettings()
    st = MutationSettings.from_mapping({"mode": "scaled", "probability": 0.1, "load": 0.1})
    assert (st.probability, st.load, st.position) == (0.1, 0.1, 0.25)
    for bad in ("fancy", {"probability": 1.5}, {"radius": -1}, {"mmax": 6}, 3):
        with pytest.raises(InputError):
            MutationSettings.from_mapping(bad)


def test_adapt_window_is_validated():
    assert MutationSettings.from_mapping({"adapt_window": 20}).adapt_window == 20
    assert MutationSettings.from_mapping({"mode": "scaled"}).adapt_window == 0
    for bad in (1, -3, 2.5, True, "20"):
        with pytest.raises(InputError, match="mutation.adapt_window"):
            MutationSettings.from_mapping({"adapt_window": bad})
