"""Self-contact between load levels: the swept node-edge check of each increment.

Analytic motions (straight lines, a rigid rotation) give the entry times by hand; the
broad phase is checked against every pair; a thin member that a fast block passes
through within one increment is found although the end state hides it.
"""

import numpy as np
import pytest

import solver.contact.self_contact as sc
from solver.geometry.continuum import Continuum

from tests.test_self_contact import join, rect_block, settings_scene

TOL = 1e-3


def one_pair(node0, node1, edge0=((0.0, 0.0), (1.0, 0.0)), edge1=None):
    """Entry fraction of one node against one edge (material on the edge's left: above a +x edge)."""
    edge1 = edge0 if edge1 is None else edge1
    x0 = np.array([*edge0, node0], dtype=float)
    x1 = np.array([*edge1, node1], dtype=float)
    return float(sc.swept_entries(x0, x1, np.array([2]), np.array([0]), np.array([1]), TOL)[0])


@pytest.mark.parametrize("node0, node1, entry", [
    ((0.5, -1.0), (0.5, 3.0), 0.25),  # straight through, and out of a thin member beyond
    ((0.7, -0.1), (1.3, 0.2), 1.0 / 3.0),  # cuts the corner at the edge's end and leaves its span
    ((0.5, -1.0), (0.5, 2.0 * TOL), 1.0 / (1.0 + 2.0 * TOL)),  # ends twice the tolerance deep
])
def test_a_node_that_goes_deeper_than_the_tolerance_is_caught_at_its_entry(node0, node1, entry):
    assert one_pair(node0, node1) == pytest.approx(entry, abs=1e-12)


@pytest.mark.parametrize("node0, node1", [
    ((0.5, -1.0), (0.5, 0.5 * TOL)),  # stops within the tolerated penetration
    ((0.5, 0.5), (0.5, 2.0)),  # starts behind the edge (another face of the member)
    ((1.5, -1.0), (1.5, 1.0)),  # passes beside the edge, never over it
    ((-0.5, -0.2), (1.5, -0.2)),  # slides along, outside
])
def test_a_node_that_does_not_enter_is_not_caught(node0, node1):
    assert one_pair(node0, node1) == np.inf


def test_an_edge_that_sweeps_over_a_still_node():
    """The edge moves down by 2 onto and past a node 1 below it: entry at half the motion."""
    assert one_pair((0.5, -1.0), (0.5, -1.0), edge1=((0.0, -2.0), (1.0, -2.0))) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("degrees", [5.0, 60.0, 120.0])
def test_a_rigid_rotation_never_enters(degrees):
    """Node and edge turn together about the origin, the node 0.01 mm outside: the linear sweep
    of a rotation scales cross(edge, node) by a positive factor, so the gap never closes."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    turn = lambda p: (c * p[0] - s * p[1], s * p[0] + c * p[1])  # noqa: E731
    edge0, node = ((2.0, 0.0), (3.0, 0.0)), (2.5, -0.01)
    assert one_pair(node, turn(node), edge0, (turn(edge0[0]), turn(edge0[1]))) == np.inf


def strip_and_block(thickness_cells=1):
    """A strip 6 x 0.5*k mm (k rows) and a 1 x 1 mm block 0.5 mm above its middle (its sides between the strip's nodes)."""
    nodes, cells = join(rect_block(6, thickness_cells, 6.0, 0.5 * thickness_cells),
                        rect_block(1, 1, 1.0, 1.0, x0=2.25, y0=0.5 * thickness_cells + 0.5))
    return nodes, cells


def term_of(nodes, cells):
    continuum = Continuum(np.arange(len(cells)), np.arange(len(nodes)), nodes, cells,
                          np.zeros(len(nodes), dtype=bool), 0, 0, 0.0)
    return sc.self_contact_term(settings_scene(self_contact="on"), continuum)


def test_broad_phase_keeps_every_pair_the_sweep_would_catch():
    """Large random motions of the strip and block: the caught pairs among the broad phase's
    are exactly the caught pairs among all node-edge pairs."""
    nodes, cells = strip_and_block()
    boundary = sc.boundary_loops(nodes, cells)
    rng = np.random.default_rng(3)
    total = 0
    for _ in range(20):
        x0 = nodes + rng.normal(0.0, 0.05, nodes.shape)
        x1 = nodes + rng.normal(0.0, 0.8, nodes.shape)
        s, m = np.meshgrid(boundary.nodes, np.arange(len(boundary.edges)), indexing="ij")
        s, m = s.ravel(), m.ravel()
        own = (s == boundary.edges[m, 0]) | (s == boundary.edges[m, 1])
        s, m = s[~own], m[~own]
        every = sc.swept_entries(x0, x1, s, boundary.edges[m, 0], boundary.edges[m, 1], TOL)
        caught = set(zip(s[np.isfinite(every)], m[np.isfinite(every)]))
        bs, bm = sc.swept_pairs(boundary, x0, x1)
        found = sc.swept_entries(x0, x1, bs, boundary.edges[bm, 0], boundary.edges[bm, 1], TOL)
        assert caught == set(zip(bs[np.isfinite(found)], bm[np.isfinite(found)]))
        total += len(caught)
    assert total > 20  # the motions do make nodes enter edges


def test_a_block_that_passes_through_a_thin_member_within_one_increment_is_found():
    """The block drops 2.5 mm in one increment, through the 0.5 mm strip to below it: the end
    state crosses nowhere, the sweep finds the entry when the block's lower face meets the
    strip's upper face (0.5 mm of the 2.5 mm: a fifth of the increment)."""
    nodes, cells = strip_and_block()
    term = term_of(nodes, cells)
    block = nodes[:, 1] > 0.75
    u1 = np.zeros_like(nodes)
    u1[block, 1] = -2.5
    u0, u1 = np.zeros(nodes.size), u1.ravel()
    assert term.crossings(u1) == 0  # the end state hides it
    assert term.swept(u0, u1, term.initial_state()) == pytest.approx(0.2, abs=1e-9)
    halfway = 0.5 * u1  # and the midpoint of the motion shows it
    assert term.crossings(halfway) > 0
    short = u1 * 0.19  # stopping short of the strip: nothing to find
    assert term.swept(u0, short, term.initial_state()) == np.inf


def test_a_node_past_the_far_face_of_a_thin_member_is_not_a_missed_pair():
    """The end-state check for pairs the search missed (which redoes the increment, and
    after three redos cuts it back) counts a node behind an edge only where the edge sees
    it through the material: the 1 mm block pushed into the 0.25 mm strip is a missed
    pair; moved on to just below the strip, its top nodes are behind the strip's upper
    edges by less than the contact depth but past its lower face: not a pair."""
    nodes, cells = join(rect_block(6, 1, 6.0, 0.25), rect_block(1, 1, 1.0, 1.0, x0=2.25, y0=1.0))
    term = term_of(nodes, cells)
    block = nodes[:, 1] > 0.5
    top_face = 0.25

    def block_at(bottom):
        u = np.zeros_like(nodes)
        u[block, 1] = bottom - 1.0
        return u.ravel()

    empty = term.initial_state()
    into = block_at(top_face - 0.1)  # bottom face 0.1 mm inside the strip
    assert term.missed(into, empty)
    below = block_at(-1.1)  # top face 0.1 mm below the strip: 0.35 mm behind its upper edges' lines
    gaps = term.gaps(below, term._near(nodes + below.reshape(-1, 2), term.depth))
    assert np.any((gaps < 0.0) & (gaps > -term.depth))  # the line gaps alone would call it contact
    assert not term.missed(below, empty)


def test_a_loop_turned_inside_out_is_counted():
    """Mirroring the block (x -> 2 * 2.75 - x, a reflection) turns its loop clockwise; the
    strip's loop keeps its turn; a rigid motion of both turns none."""
    nodes, cells = strip_and_block()
    term = term_of(nodes, cells)
    block = nodes[:, 1] > 0.75
    assert term.inverted_loops(np.zeros(nodes.size)) == 0
    mirrored = np.zeros_like(nodes)
    mirrored[block, 0] = 2.0 * (2.75 - nodes[block, 0])
    assert term.inverted_loops(mirrored.ravel()) == 1
    c, s = np.cos(2.0), np.sin(2.0)
    turned = nodes @ np.array([[c, s], [-s, c]]) + [3.0, -1.0] - nodes
    assert term.inverted_loops(turned.ravel()) == 0


def test_contacts_are_told_apart_along_the_boundary():
    """contact_changes: a contact that spreads along a face is not a new one; one away from
    every contact of the start is (its pairs are returned); a contact of the start with
    nothing left near it has lifted off."""
    from types import SimpleNamespace

    nodes, cells = strip_and_block()
    term = term_of(nodes, cells)
    boundary, ne = term.boundary, term.ne
    strip_top = np.flatnonzero(np.isclose(nodes[:, 1], 0.5) & (nodes[:, 0] > 0.2) & (nodes[:, 0] < 5.8))
    order = np.argsort(boundary.position[strip_top])
    strip_top = strip_top[order]  # consecutive along the strip's boundary loop
    block_bottom_edge = int(np.flatnonzero(np.isclose(nodes[boundary.edges[:, 0], 1], 1.0)
                                           & np.isclose(nodes[boundary.edges[:, 1], 1], 1.0))[0])

    def state_acting(slaves):
        keys = np.sort(np.asarray(slaves, dtype=np.int64) * ne + block_bottom_edge)
        state = sc.SelfContactState.empty(keys)
        state.last = SimpleNamespace(active=np.ones(len(keys), dtype=bool))
        return state

    touching = np.zeros(len(nodes), dtype=bool)
    touching[strip_top[3]] = True
    new, lifted = term.contact_changes(touching, state_acting([strip_top[3], strip_top[5]]))  # spread by 2 steps
    assert len(new) == 0 and not lifted
    new, lifted = term.contact_changes(touching, state_acting([strip_top[3], strip_top[8]]))  # 5 steps away
    assert list(new // ne) == [strip_top[8]] and not lifted
    new, lifted = term.contact_changes(touching, state_acting([]))
    assert len(new) == 0 and lifted
    new, lifted = term.contact_changes(np.zeros(len(nodes), dtype=bool), state_acting([strip_top[3]]))  # first touch
    assert list(new // ne) == [strip_top[3]] and not lifted
