"""A seeded suite of target paths on several scenes, split into a tuning and a held-out half.

The synthesis is judged on targets and scenes it was not tuned on. This module draws
them (docs/synthesis.md section 12):

* **families** of analytic targets, each drawn from its own generator
  ``default_rng([seed, scene code, family code, index])``:

  - ``kink1``: one sharp kink of +-30..90 deg at 25-75 % of the length;
  - ``kink2``: two kinks, at 25-45 % and 55-75 %, of +-30..90 deg each;
  - ``arc_legs``: one kink of +-30..90 deg at 30-70 % between legs that are arcs
    turning +-10..30 deg each (curvature a designer draws, which is not a kink);

  every one with a length of 2-8 mm and a start direction anywhere in 0-360 deg;
* **planted** targets (:func:`planted_target`): the traced path of a design that
  exists and turns at a contact, so that a search that misses it has a search
  problem, not an unreachable target;
* the **split**: within each (scene, family) the targets are shuffled by the seed and
  alternate between ``tuning`` and ``held_out``, so both halves hold every family on
  every scene.

Everything here is pure (numpy; no files): :mod:`benchmarks.target_suite` writes the
suite's files and plants the designs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Scenes of the suite (configs/scenes/<name>.yaml) in a fixed order (their code is the index).
SCENES = ("paper2016", "bracket", "tower")
#: Analytic families and how many targets of each a scene gets.
FAMILIES = {"kink1": 4, "kink2": 2, "arc_legs": 2}
#: Range of a kink's turn magnitude (deg), of a target's length (mm), of an arc leg's turn (deg).
KINK_TURN = (30.0, 90.0)
LENGTH = (2.0, 8.0)
ARC_TURN = (10.0, 30.0)
#: Largest spacing of the vertices that draw an arc leg, as a share of the length.
ARC_SPACING = 0.02
#: A planted design's traced path must turn by at least this (deg) at a contact to plant a target.
PLANTED_MIN_TURN = 25.0
#: ... and be at least this long (mm).
PLANTED_MIN_LENGTH = 1.5
HALVES = ("tuning", "held_out")


@dataclass(frozen=True)
class SuiteTarget:
    """One target of the suite.

    Attributes
    ----------
    name : str
        ``<scene>-<family>-<index>``.
    scene : str
        One of :data:`SCENES`.
    family : str
        ``kink1``, ``kink2``, ``arc_legs`` or ``planted``.
    points : ndarray, shape (q, 2)
        Displacement path of the output port (mm), starting at the origin.
    params : dict
        What was drawn: ``length`` (mm), ``direction`` (deg), ``kinks`` (list of
        ``[fraction, turn deg]``), ``arcs`` (turn of each leg, deg) and, for a planted
        target, ``source`` (the design), ``levels`` and ``load_fraction`` (where its
        prefix ends) and ``turn`` (its largest turn at a contact, deg).
    half : str
        ``tuning`` or ``held_out``.
    """

    name: str
    scene: str
    family: str
    points: np.ndarray
    params: dict = field(default_factory=dict)
    half: str = ""

    def note(self):
        """One line describing the target for its file."""
        p = self.params
        if self.family == "planted":
            return (f"Planted on {self.scene} ({self.half} half): the traced path of the design {p['source']} "
                    f"up to {p['load_fraction']:.2f} of its load, which turns {p['turn']:+.0f} deg at a contact.")
        kinks = ", ".join(f"{t:+.0f} deg at {100 * u:.0f} %" for u, t in p["kinks"])
        arcs = f"; legs arcs turning {', '.join(f'{a:+.0f}' for a in p['arcs'])} deg" if p.get("arcs") else ""
        return (f"Suite target on {self.scene} ({self.half} half): {p['length']:.2f} mm starting at "
                f"{p['direction']:.0f} deg; kinks {kinks}{arcs}.")


def polyline(direction_deg, pieces):
    """Vertices of a path from the origin made of pieces (length mm, turn at its start deg,
    arc turn over the piece deg, vertices of the arc).

    Returns
    -------
    ndarray, shape (q, 2)
    """
    pts, heading = [np.zeros(2)], math.radians(direction_deg)
    for length, corner, arc, count in pieces:
        heading += math.radians(corner)
        step_turn = math.radians(arc) / count
        for _ in range(count):
            # Each sub-segment's heading is the arc's mean over it: the vertices lie on the arc.
            heading += 0.5 * step_turn
            pts.append(pts[-1] + length / count * np.array([math.cos(heading), math.sin(heading)]))
            heading += 0.5 * step_turn
    return np.array(pts)


def _signed_turn(rng, bounds=KINK_TURN):
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(*bounds))


def draw_kink1(rng):
    """(params, points) of a one-kink target."""
    length, direction = rng.uniform(*LENGTH), rng.uniform(0.0, 360.0)
    u, turn = rng.uniform(0.25, 0.75), _signed_turn(rng)
    points = polyline(direction, [(u * length, 0.0, 0.0, 1), ((1 - u) * length, turn, 0.0, 1)])
    return {"length": length, "direction": direction, "kinks": [[u, turn]]}, points


def draw_kink2(rng):
    """(params, points) of a two-kink target."""
    length, direction = rng.uniform(*LENGTH), rng.uniform(0.0, 360.0)
    u1, u2 = rng.uniform(0.25, 0.45), rng.uniform(0.55, 0.75)
    t1, t2 = _signed_turn(rng), _signed_turn(rng)
    points = polyline(direction, [(u1 * length, 0.0, 0.0, 1), ((u2 - u1) * length, t1, 0.0, 1),
                                  ((1 - u2) * length, t2, 0.0, 1)])
    return {"length": length, "direction": direction, "kinks": [[u1, t1], [u2, t2]]}, points


def draw_arc_legs(rng):
    """(params, points) of a target with one kink between two arc legs."""
    length, direction = rng.uniform(*LENGTH), rng.uniform(0.0, 360.0)
    u, turn = rng.uniform(0.30, 0.70), _signed_turn(rng)
    arcs = [_signed_turn(rng, ARC_TURN), _signed_turn(rng, ARC_TURN)]
    pieces = [(u * length, 0.0, arcs[0], math.ceil(u / ARC_SPACING)),
              ((1 - u) * length, turn, arcs[1], math.ceil((1 - u) / ARC_SPACING))]
    return {"length": length, "direction": direction, "kinks": [[u, turn]], "arcs": arcs}, polyline(direction, pieces)


DRAWS = {"kink1": draw_kink1, "kink2": draw_kink2, "arc_legs": draw_arc_legs}


def analytic_targets(seed, scenes=SCENES, families=None):
    """Every analytic target of the suite, unsplit (``half`` empty).

    Parameters
    ----------
    seed : int
    scenes : sequence of str
        A subset of :data:`SCENES`.
    families : dict, optional
        Family -> count (default :data:`FAMILIES`).
    """
    families = FAMILIES if families is None else families
    out = []
    for scene in scenes:
        for family, count in families.items():
            for index in range(count):
                rng = np.random.default_rng([int(seed), SCENES.index(scene), list(DRAWS).index(family), index])
                params, points = DRAWS[family](rng)
                out.append(SuiteTarget(f"{scene}-{family}-{index}", scene, family, points, params))
    return out


def split(targets, seed):
    """The targets with ``half`` set: within each (scene, family), a seeded shuffle and
    then alternately tuning and held out (the first of each group is tuning)."""
    groups = {}
    for t in targets:
        groups.setdefault((t.scene, t.family), []).append(t)
    out = []
    for (scene, family), group in groups.items():
        key = [int(seed), SCENES.index(scene), sum(map(ord, family))]
        order = np.random.default_rng(key).permutation(len(group))
        for rank, i in enumerate(order):
            t = group[int(i)]
            out.append(SuiteTarget(t.name, t.scene, t.family, t.points, t.params, HALVES[rank % 2]))
    return sorted(out, key=lambda t: t.name)


def planted_target(scene_name, index, traced, load_factors, onset_levels, source):
    """A planted target from a design's traced path, or None if the path does not qualify.

    The target is the traced path (displacements from the undeformed port) up to the
    first kink that no contact causes (cut ``KINK_STRETCH`` before it: a bend of a few
    degrees late in a traced path, where a member stiffens, is no part of the contact's
    kink). It qualifies when it is at least :data:`PLANTED_MIN_LENGTH` long, the
    designer's path error of that prefix against itself finds a kink of at least
    :data:`PLANTED_MIN_TURN` caused by a contact onset, and the design's own prefix
    meets the whole bar against it (so the target is reachable by the design at the
    load where the prefix ends).

    Parameters
    ----------
    scene_name : str
    index : int
        Index among the scene's planted targets.
    traced : ndarray, shape (n+1, 2)
        Output-port positions (mm), undeformed first.
    load_factors : ndarray, shape (n+1,)
        Load fraction of every level.
    onset_levels : sequence of int
        Levels where a contact starts.
    source : str
        Where the design comes from (a file, or a random draw's family/seed/index).
    """
    from campaign.search.path_error import KINK_STRETCH, drop_repeated_points, path_error

    raw = np.asarray(traced, dtype=float)
    raw = raw - raw[0]
    p = drop_repeated_points(raw)
    if len(p) < 3:
        return None
    kinks = path_error(raw, p, onset_levels=onset_levels).kinks
    loose = [k for k in kinks if not k.contact_onset]
    levels = len(raw)
    if loose:
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
        levels = int(np.searchsorted(s / s[-1], loose[0].start - KINK_STRETCH, "right"))
    prefix = raw[:levels]
    onsets = [i for i in onset_levels if i < levels]
    p = drop_repeated_points(prefix)
    length = float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0
    if length < PLANTED_MIN_LENGTH or len(p) < 3:
        return None
    own = path_error(prefix, p, onset_levels=onsets)
    caused = [k for k in own.kinks if k.contact_onset and abs(k.drawn_turn) >= PLANTED_MIN_TURN]
    if not caused or not own.meets()["all"]:
        return None
    turn = max((k.drawn_turn for k in caused), key=abs)
    params = {"source": source, "length": length, "turn": float(turn), "levels": levels,
              "load_fraction": float(np.asarray(load_factors, dtype=float)[levels - 1]),
              "direction": float(np.degrees(np.arctan2(*(p[1] - p[0])[::-1]))),
              "kinks": [[k.target_fraction, k.drawn_turn] for k in own.kinks]}
    return SuiteTarget(f"{scene_name}-planted-{index}", scene_name, "planted", p, params)
