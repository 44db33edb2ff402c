"""Contact between load levels, verified at 40 times finer load stepping (slow tier).

The check shares no code with the solver: the deformed cells of every converged level
become shapely polygons, and the area by which they overlap (the sum of the cell areas
minus the area of their union) is what members that pass into each other would show.
Each case is analysed at its own load stepping and at 40 times as many nominal steps;
neither members nor discs may overlap the material beyond the contact's tolerated
penetration, their paths must
agree at the coarse levels, and the load at which contact starts must lie in the same
bracket.

Cases: the six best designs of the README's main job (tests/hard/designs/mainjob-*),
and hand-made ones on the C of tests/hard/test_hard_self_contact.py: the tip reaching
the lower arm within a single load step, the same with a lower arm one cell thick
(a thin member hit within one increment), and the E of tests/test_self_contact.py (a second
contact while the first holds).

    python -m pytest -m slow tests/hard/test_hard_fine_steps.py -s    # -s: the numbers of each case
"""

import os

import numpy as np
import pytest

from solver import Design, Scene, Status, analyze

from hardcase import sculpted
from test_hard_self_contact import c_scene
from helpers import config_path

pytestmark = pytest.mark.slow
shapely = pytest.importorskip("shapely")

#: Finer stepping of the reference.
FINER = 40


def overlap_areas(result):
    """Per converged level, the area (mm^2) by which the deformed cells overlap each other and
    the largest area by which a disc overlaps them (shapely only; the discs of these cases
    do not move; a disc is a 256-gon on its circle)."""
    from shapely.geometry import Point, Polygon
    from shapely.ops import unary_union

    discs = [Point(x, y).buffer(r, quad_segs=64) for x, y, r in np.asarray(result.discs).reshape(-1, 3) if r > 0]
    members, pinned = [], []
    for d in result.displacements:
        x = result.nodes + d
        polygons = [Polygon(x[c]) for c in result.cells]
        material = unary_union(polygons)
        members.append(sum(p.area for p in polygons) - material.area)
        pinned.append(max((disc.intersection(material).area for disc in discs), default=0.0))
    return np.array(members), np.array(pinned)


def allowed_overlap(scene, result):
    """The tolerated penetration delta over ten cell radii of contact (mm^2): a contact's
    overlap, far below what one member passing into another shows (the member's thickness
    squared, 0.1-1 mm^2)."""
    return scene.contact.penetration_tol * scene.cell_radius * 10.0 * scene.cell_radius


def path_at(result, factors):
    """The result's output path at load factors ``factors`` (linear in the load factor), (k, 2)."""
    lf, path = np.asarray(result.load_factors), np.asarray(result.path)
    return np.column_stack([np.interp(factors, lf, path[:, j]) for j in (0, 1)])


def first_touch(result):
    """Load factor of the first level with self-contact or a disc in contact (None: never)."""
    for lf, own, discs in zip(result.load_factors, result.self_contact, result.contact):
        if own.pairs or np.any(discs.active):
            return float(lf)
    return None


def verify(scene, design, path_tol, finer=FINER):
    """Coarse and fine analyses of one case; returns (coarse, fine) after the checks."""
    coarse = analyze(scene, design, deadline=900.0)
    steps = scene.fidelity.load_steps * finer
    # The reference runs without the campaign's budget on unstable increments, which can end
    # a finely stepped analysis at a limit point that coarse steps pass.
    fine_scene = scene.with_changes(fidelity={"load_steps": steps}, limits={"max_unstable_failures": 0})
    fine = analyze(fine_scene, design, deadline=1800.0)
    assert coarse.status == Status.CONVERGED, coarse.reason
    assert fine.status == Status.CONVERGED, fine.reason
    overlaps = []
    for result in (coarse, fine):
        members, pinned = overlap_areas(result)
        overlaps.append((members.max(), pinned.max()))
        assert members.max() <= allowed_overlap(scene, result), (members.max(), int(np.argmax(members)))
        assert pinned.max() <= allowed_overlap(scene, result), (pinned.max(), int(np.argmax(pinned)))
    # Paths at the coarse levels, against their length (the target scale of a designer).
    length = np.sum(np.linalg.norm(np.diff(fine.path, axis=0), axis=1))
    gap = np.linalg.norm(coarse.path - path_at(fine, coarse.load_factors), axis=1).max()
    assert gap <= path_tol * max(length, 1e-9), (gap, length)
    # The first touch: the coarse bracket [previous level, touching level] holds the fine one's
    # touching level to within one fine nominal step.
    touch, fine_touch = first_touch(coarse), first_touch(fine)
    print(f"\n  {len(coarse.load_factors)} / {len(fine.load_factors)} levels; largest overlap of members "
          f"{overlaps[0][0]:.2g} / {overlaps[1][0]:.2g}, of a disc {overlaps[0][1]:.2g} / {overlaps[1][1]:.2g} mm^2 "
          f"(allowed {allowed_overlap(scene, coarse):.2g}); path gap {gap:.3g} mm = "
          f"{100 * gap / max(length, 1e-9):.3g} % of {length:.3g} mm; first touch {touch} / {fine_touch}")
    assert (touch is None) == (fine_touch is None)
    if touch is not None:
        k = int(np.searchsorted(coarse.load_factors, touch))
        below = coarse.load_factors[k - 1]
        assert below - 1.0 / steps <= fine_touch <= touch + 1.0 / steps, (below, touch, fine_touch)
    return coarse, fine


MAIN_JOB = [f"mainjob-chain{c}.yaml" for c in range(6)]


@pytest.mark.parametrize("name", MAIN_JOB)
def test_main_job_best_design_at_forty_times_finer_steps(name):
    """Path within 1 % of its length at every coarse level, no overlap, same first touch."""
    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml")).with_changes(contact={"rest_overlap": "drop"})
    design = Design.from_yaml(os.path.join(os.path.dirname(__file__), "designs", name))
    verify(scene, design, path_tol=0.01)


@pytest.mark.parametrize("load", [40.0, 80.0])
def test_the_c_closing_within_one_load_step(load):
    """One nominal step: the tip meets the lower arm inside it; the step is cut where it touches."""
    scene, keep = c_scene(steps=1)
    verify(scene, sculpted(scene, keep, load), path_tol=0.01)


@pytest.mark.parametrize("load", [60.0, 150.0])
def test_a_thin_member_hit_within_one_load_step(load):
    """The C with a lower arm one cell thick: the tip hits it within the one nominal step."""
    from hardcase import cell_index

    scene, keep = c_scene(steps=1)
    row, col = cell_index(scene.mesh)
    verify(scene, sculpted(scene, keep & ~((row == 1) & (col > 3)), load), path_tol=0.01)


def test_a_second_contact_while_the_first_holds():
    """The E of tests/test_self_contact.py: the lower slit closes while the upper one is closed."""
    from test_self_contact import e_shape

    scene, design, _ = e_shape(5)
    verify(scene, design, path_tol=0.01)
