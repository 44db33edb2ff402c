"""The fabrication check against shapes whose answers are known by hand.

Meshes of unit squares (mm) make the thickness, gap, area and piece count exact:
a frame of outer side 10 and hole side 6 has members 2 mm thick and a 6 mm hole.
"""

import numpy as np
import pytest

from campaign.report.fabrication import (cell_pieces, classify_pieces, fabrication_check, fabrication_text,
                                         feature_sizes)


def square_mesh(filled):
    """Nodes (p, 2) and counter-clockwise quad cells (c, 4) of the unit squares where ``filled`` (ny, nx)."""
    ny, nx = filled.shape
    index = lambda i, j: j * (nx + 1) + i  # noqa: E731  node at column i, row j
    nodes = np.array([(i, j) for j in range(ny + 1) for i in range(nx + 1)], dtype=float)
    cells = np.array([[index(i, j), index(i + 1, j), index(i + 1, j + 1), index(i, j + 1)]
                      for j in range(ny) for i in range(nx) if filled[j, i]], dtype=np.int64)
    return nodes, cells


def frame(outer=10, hole=6):
    filled = np.ones((outer, outer), dtype=bool)
    k = (outer - hole) // 2
    filled[k:k + hole, k:k + hole] = False
    return filled


def test_frame_members_and_hole():
    nodes, cells = square_mesh(frame())
    (thin, _), (gap, gap_at) = feature_sizes(nodes, cells)
    assert thin == pytest.approx(2.0, abs=1e-12)
    assert gap == pytest.approx(6.0, abs=1e-12)
    assert 2.0 <= gap_at[0] <= 8.0 and 2.0 <= gap_at[1] <= 8.0  # across the hole


def test_solid_block_has_no_gap():
    nodes, cells = square_mesh(np.ones((3, 7), dtype=bool))
    (thin, _), (gap, _) = feature_sizes(nodes, cells)
    assert thin == pytest.approx(3.0, abs=1e-12)
    assert gap == np.inf


def three_blocks(gap=2):
    """A 4x4 block at x 0..4, a 2x4 block ``gap`` mm to its right, then a 1x4 block 3 mm further."""
    filled = np.zeros((4, 4 + gap + 2 + 3 + 1), dtype=bool)
    filled[:, :4] = True
    filled[:, 4 + gap:4 + gap + 2] = True
    filled[:, 4 + gap + 2 + 3:] = True
    return square_mesh(filled)


def test_pieces_roles_and_areas():
    nodes, cells = three_blocks()
    assert len(np.unique(cell_pieces(cells, len(nodes)))) == 3
    fixed = nodes[:, 1] == 0  # every piece stands on a support
    input_node = int(np.flatnonzero((nodes[:, 0] == 0) & (nodes[:, 1] == 4))[0])
    touching = np.zeros((3, len(nodes)), dtype=bool)
    touching[2, np.flatnonzero(nodes[:, 0] == 6)] = True  # the middle block is pressed at the last level
    pieces = classify_pieces(nodes, cells, fixed, input_node, touching)
    assert [(p.role, p.area) for p in pieces] == [("mechanism", 16.0), ("touched", 8.0), ("dead", 4.0)]
    assert all(p.supported for p in pieces)
    unknown = classify_pieces(nodes, cells, fixed, input_node, None)
    assert [p.role for p in unknown] == ["mechanism", "unknown", "unknown"]


def test_check_volume_without_dead_and_gap_between_pieces():
    nodes, cells = three_blocks(gap=2)
    input_node = int(np.flatnonzero((nodes[:, 0] == 0) & (nodes[:, 1] == 4))[0])
    check = fabrication_check(nodes, cells, nodes[:, 1] == 0, input_node, touching=np.zeros((2, len(nodes)), bool))
    d = check.as_dict()
    assert d["pieces"] == 3 and d["roles"] == {"mechanism": 1, "dead": 2}
    assert d["area"] == 28.0 and d["carrying_area"] == 16.0 and d["dead_area"] == 12.0
    assert d["narrowest_gap"] == pytest.approx(2.0, abs=1e-12)
    assert d["thinnest_member"] == pytest.approx(1.0, abs=1e-12)  # the 1 mm wide block
    assert len(check.dead_cells()) == 12
    assert d["passes"] is None  # no process minimum set


def test_disc_clearance_and_verdict():
    nodes, cells = square_mesh(frame())
    discs = np.array([[5.0, 5.0, 2.5],  # in the 6 mm hole: clears the frame by 0.5 mm
                      [5.0, 5.0, 0.0]])  # not simulated: no clearance to check
    check = fabrication_check(nodes, cells, nodes[:, 1] == 0, 0, discs, min_feature=0.4)
    np.testing.assert_allclose(check.disc_clearance, [0.5], atol=1e-12)
    assert check.failures == [] and check.as_dict()["passes"] is True
    strict = fabrication_check(nodes, cells, nodes[:, 1] == 0, 0, discs, min_feature=2.5)
    assert len(strict.failures) == 2  # the 2 mm members and the 0.5 mm clearance; the 6 mm hole passes
    assert strict.failures[0].startswith("thinnest member 2 mm")
    assert "FAILS" in fabrication_text(strict.as_dict(), markup=False)


def test_disc_in_the_material_fails_any_minimum():
    nodes, cells = square_mesh(frame())
    check = fabrication_check(nodes, cells, nodes[:, 1] == 0, 0, np.array([[1.0, 5.0, 0.3]]), min_feature=0.01)
    assert check.disc_clearance[0] == -np.inf
    assert check.failures == ["1 disc(s) clear the material by less (a disc's centre is inside the material)"]


def test_closest_approach_is_reported():
    nodes, cells = square_mesh(frame())
    check = fabrication_check(nodes, cells, nodes[:, 1] == 0, 0, member_approach=-0.003)
    text = fabrication_text(check.as_dict(), markup=False)
    assert "member-member -0.003 mm" in text and "member-disc" not in text
