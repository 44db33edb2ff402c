"""Hard cases: contact with rigid discs on a clamped honeycomb strip pressed down.

The strip is ``helpers.cantilever_scene(40, 4)`` (69 x 6 mm, clamped at x < 0.9 mm),
loaded downwards at the middle of its free end; discs are placed below it at a
chosen gap (scene obstacles, or design masks with s = 1 outside the strip).
"""

import numpy as np
import pytest

from solver import Design, Status
from solver.contact.discs import boundary_edges, segment_gaps
from solver.inputs.scene import Obstacle

from hardcase import run_case
from helpers import cantilever_scene

P = 20.0  #: tip load (N): 9.7 mm of free tip deflection
CONTACT_OK = {Status.CONVERGED}


@pytest.fixture(scope="module")
def strip():
    scene, L, h = cantilever_scene(40, 4, 1.0, load_steps=10, effects={"contact": "auto"})
    return scene.with_changes(input_direction=(0.0, -1.0))


@pytest.fixture(scope="module")
def free(strip):
    return run_case(strip, Design(np.zeros((0, 5)), P), {Status.CONVERGED})


def gap(result, level, centre, radius):
    """Smallest gap (mm) between the deformed boundary at ``level`` and a disc."""
    x = result.nodes + result.displacements[level]
    edges = boundary_edges(result.cells)
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    return float(segment_gaps(a, b, np.tile(centre, (len(a), 1)), np.full(len(a), radius)).min())


def placed_below(result, level, x0, clearance, radius):
    """Centre (x0, y) of a disc whose gap to the boundary at ``level`` is ``clearance``."""
    c = np.array([x0, -30.0])
    for _ in range(50):  # the nearest boundary point moves as the disc rises: iterate
        c[1] += gap(result, level, c, radius) - clearance
    return c


def contact_normal(result, level, centre):
    """Unit normal of a disc at the deformed boundary point nearest to its centre."""
    x = result.nodes + result.displacements[level]
    edges = boundary_edges(result.cells)
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", centre - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    p = a + t[:, None] * ab
    q = p[np.argmin(np.linalg.norm(p - centre, axis=1))]
    return (q - centre) / np.linalg.norm(q - centre)


def split_force(result, level, disc, centre):
    """(normal, tangential) magnitude of the force on a disc; normal > 0 presses it."""
    force = result.contact[level].force[disc]
    n = contact_normal(result, level, centre)
    normal = -float(force @ n)
    return normal, float(np.linalg.norm(force + normal * n))


def assert_penetration_within_tolerance(result, scene):
    limit = scene.contact.penetration_tol * scene.cell_radius
    assert max(level.max_penetration for level in result.contact) <= limit * (1.0 + 1e-9)


def test_contact_touching_at_the_first_increment(strip, free):
    """A disc 2 um under the strip, 3.3 mm from its end: the strip is a propped
    cantilever from the first increment on. The prop force of a cantilever of span l
    with an overhang a loaded at its end is P (1 + 3a / 2l) (Euler-Bernoulli;
    the Timoshenko correction is 0.1 % here)."""
    radius, x0 = 2.0, 66.0
    centre = placed_below(free, 0, x0, 0.002, radius)
    scene = strip.with_changes(obstacles=(Obstacle(tuple(centre), radius),))
    result = run_case(scene, Design(np.zeros((0, 5)), P), CONTACT_OK)
    assert result.contact[1].active[0] and result.load_factors[1] < 0.1  # touching at once
    assert all(level.active[0] for level in result.contact[1:])
    assert_penetration_within_tolerance(result, scene)
    span, overhang = x0 - 0.866, scene.mesh.nodes[scene.input_node][0] - x0
    normal, tangential = split_force(result, -1, 0, centre)
    assert normal / (P * (1.0 + 1.5 * overhang / span)) == pytest.approx(1.0, abs=0.03)
    assert tangential < 1e-6 * normal  # frictionless: the force is normal to the disc
    tip = result.path[-1] - result.path[0]
    assert abs(tip[1]) < 0.05 * abs(free.path[-1][1] - free.path[0][1])  # propped


def test_grazing_contact_settles(strip, free):
    """A disc the free strip would overlap by 1 um at full load: touched only in the
    last increment, with a force of order stiffness x 1 um, and no chattering."""
    radius = 2.0
    centre = placed_below(free, -1, 50.0, -1e-3, radius)
    assert gap(free, 0, centre, radius) > 5.0
    scene = strip.with_changes(obstacles=(Obstacle(tuple(centre), radius),))
    result = run_case(scene, Design(np.zeros((0, 5)), P), CONTACT_OK)
    assert_penetration_within_tolerance(result, scene)
    assert not any(level.active[0] for level, f in zip(result.contact, result.load_factors) if f < 0.9)
    normal, tangential = split_force(result, -1, 0, centre)
    assert 0.0 <= normal < 1e-3 * P
    # The free path is followed up to the touch.
    n = min(len(free.path), 10)
    assert np.allclose(result.path[:n], free.path[:n], atol=1e-9)


def test_smallest_disc_does_not_slip_through(strip, free):
    """The smallest disc of the design space, r_min * f_max = 0.1 * 0.5 = 0.05 mm (a
    mask with s = 1), 0.5 mm under the strip where the strip moves 0.8 mm per
    increment: it must prop the strip, not tunnel through its boundary."""
    centre = placed_below(free, 0, 60.0, 0.5, 0.05)
    design = Design([[centre[0], centre[1], 0.1, 1, 0.5]], P)
    result = run_case(strip, design, CONTACT_OK)
    assert result.contact[-1].active[0]
    assert_penetration_within_tolerance(result, strip)
    for level in range(len(result.path)):
        assert gap(result, level, centre, 0.05) > -2.0 * strip.contact.penetration_tol * strip.cell_radius
    assert abs(result.path[-1][1] - result.path[0][1]) < 0.3 * abs(free.path[-1][1] - free.path[0][1])


def test_several_discs_at_once(strip, free):
    """Three mask discs under the strip (gaps 0.3, 1.5, 3.0 mm at x = 35, 52, 66):
    at 60 N all three carry load at the same time."""
    placed = [(placed_below(free, 0, x0, g, 0.5), 0.5) for x0, g in ((35.0, 0.3), (52.0, 1.5), (66.0, 3.0))]
    design = Design([[c[0], c[1], 1.0, 1, 0.5] for c, _ in placed], 3.0 * P)
    result = run_case(strip, design, CONTACT_OK)
    last = result.contact[-1]
    assert np.all(last.active)
    assert_penetration_within_tolerance(result, strip)
    for i, (c, _) in enumerate(placed):
        normal, tangential = split_force(result, -1, i, c)
        assert normal > 0.05 * P and tangential < 1e-6 * normal


def test_stick_slip_transition(strip, free):
    """mu = 0.05, a disc 2 mm under the strip near its end: open, then stick, then
    slip as the strip bends over it. Coulomb's cone holds at every level and a
    slipping contact sits on it."""
    mu, radius = 0.05, 2.0
    centre = placed_below(free, 0, 66.0, 2.0, radius)
    scene = strip.with_changes(obstacles=(Obstacle(tuple(centre), radius),), effects={"friction": mu})
    result = run_case(scene, Design(np.zeros((0, 5)), P), CONTACT_OK)
    assert result.effects["friction"]
    states = [int(level.stick[0]) for level in result.contact]
    assert states[0] == 0 and 1 in states and 2 in states
    assert states.index(1) < states.index(2)  # stick before slip
    assert_penetration_within_tolerance(result, scene)
    for k, state in enumerate(states):
        if state == 0:
            continue
        normal, tangential = split_force(result, k, 0, centre)
        assert normal > 0.0
        assert tangential <= mu * normal * (1.0 + 1e-3)
        if state == 2:
            assert tangential == pytest.approx(mu * normal, rel=0.01)
