"""The designer's path error against geometry computed by hand."""

import math

import numpy as np
import pytest

from campaign.search.path_error import BAR, path_error, point_polyline_distance, target_kinks


def rot(points, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.asarray(points, dtype=float) @ np.array([[c, s], [-s, c]])


def test_identical_paths_have_no_error_wherever_the_port_is():
    target = [[0, 0], [2, 0], [2, 1.5]]
    e = path_error(np.asarray(target) + [10.0, -3.0], target)
    assert e.hausdorff == pytest.approx(0, abs=1e-12) and e.mean == pytest.approx(0, abs=1e-12)
    assert e.pointwise_mean == pytest.approx(0, abs=1e-12)
    assert e.length_ratio == pytest.approx(1) and e.direction_error == pytest.approx(0, abs=1e-9)
    (k,) = e.kinks
    assert k.target_turn == pytest.approx(90) and k.traced_turn == pytest.approx(90)
    assert k.target_fraction == pytest.approx(2 / 3.5) and k.contact_onset is None
    assert e.meets()["kink_turn"] and e.meets()["legs"] and not e.meets()["all"]  # onsets unknown


def test_half_length_straight_path():
    # Traced: 0..L/2 along x; target 0..L. Directed distances: traced->target 0,
    # target->traced max(0, s - L/2): Hausdorff L/2, directed mean L/8, mean (0 + L/8)/2 = L/16.
    # Corresponding points: |s L/2 - s L| = s L/2, mean L/4.
    L = 4.0
    e = path_error([[0, 0], [L / 2, 0]], [[0, 0], [L, 0]])
    assert e.hausdorff == pytest.approx(L / 2) and e.hausdorff_rel == pytest.approx(0.5)
    assert e.mean == pytest.approx(L / 16, rel=1e-4)
    assert e.pointwise_mean == pytest.approx(L / 4, rel=1e-9)
    assert e.length_ratio == pytest.approx(0.5) and e.direction_error == pytest.approx(0, abs=1e-9)
    assert not e.meets()["length"] and not e.meets()["hausdorff"]


def test_parallel_offset_line():
    e = path_error([[0, 0.3], [5, 0.3]], [[0, 0], [5, 0]])  # anchored at (0, 0.3): no offset left
    assert e.hausdorff == pytest.approx(0, abs=1e-12)
    # The anchor is the traced start; an offset *after* the start is an error.
    e = path_error([[0, 0], [0, 0.5], [5, 0.5]], [[0, 0], [5, 0]])
    assert e.hausdorff == pytest.approx(0.5)  # every far traced point is 0.5 above the target


def test_rotated_copy_of_a_straight_line():
    # A segment of length L rotated by a about its start: the far end is L sin a from the
    # other segment (a <= 90 deg), so Hausdorff = L sin a; corresponding points are s*2L sin(a/2)
    # apart, mean L sin(a/2); the directed mean distance is the mean of s L sin a, L sin(a)/2.
    L, a = 3.0, 40.0
    e = path_error(rot([[0, 0], [L, 0]], a), [[0, 0], [L, 0]])
    assert e.hausdorff == pytest.approx(L * math.sin(math.radians(a)))
    assert e.pointwise_mean == pytest.approx(L * math.sin(math.radians(a / 2)))
    assert e.mean == pytest.approx(L * math.sin(math.radians(a)) / 2, rel=1e-4)
    assert e.direction_error == pytest.approx(a)
    e = path_error(rot([[0, 0], [L, 0]], -a), [[0, 0], [L, 0]])
    assert e.direction_error == pytest.approx(-a)


def test_rotated_l_path_keeps_its_turn_and_is_off_by_its_rotation():
    target = np.array([[0, 0], [3, 0], [3, 2]])
    e = path_error(rot(target, 90), target)
    assert e.direction_error == pytest.approx(90)
    (k,) = e.kinks
    assert k.traced_turn == pytest.approx(90) and k.turn_error == pytest.approx(0, abs=1e-9)
    # Rotated end (-2, 3): to the target, nearest is its first leg start region: distance to
    # segment (0,0)-(3,0) is hypot(2, 3); to the leg x = 3 it is hypot(5, 1); Hausdorff is the
    # larger of the directed maxima, which by symmetry of the rotation is hypot(2, 3).
    assert e.hausdorff == pytest.approx(math.hypot(2, 3))


def test_straight_path_misses_the_kink_of_an_l_target():
    # Target (0,0)-(a,0)-(a,b); traced straight (0,0)-(a+b,0). Farthest points: target's end
    # (a,b) is b from the x axis; traced end (a+b,0) is b from the leg x = a. Hausdorff b.
    a, b = 3.0, 1.0
    e = path_error([[0, 0], [a + b, 0]], [[0, 0], [a, 0], [a, b]])
    assert e.hausdorff == pytest.approx(b)
    assert e.length_ratio == pytest.approx(1) and e.direction_error == pytest.approx(0, abs=1e-9)
    (k,) = e.kinks
    assert k.target_turn == pytest.approx(90) and k.traced_turn == pytest.approx(0, abs=1e-9)
    assert k.traced_fraction == pytest.approx(a / (a + b)) and k.distance == pytest.approx(0)
    m = e.meets()
    assert m["hausdorff"] == (b / (a + b) <= BAR["hausdorff_rel"])  # 0.25: close, but smooth
    assert m["direction"] and m["length"] and not m["kink_turn"] and not m["all"]


def test_turn_is_measured_over_the_windows_not_one_vertex():
    # The traced path turns by 45 deg through a rounded corner of three small steps; the
    # chord over the windows sees the whole 45 deg.
    pts = [[0, 0], [2, 0]]
    ang = 0.0
    for _ in range(3):
        ang += 15
        pts.append([pts[-1][0] + 0.05 * math.cos(math.radians(ang)), pts[-1][1] + 0.05 * math.sin(math.radians(ang))])
    end = np.array(pts[-1]) + 2 * np.array([math.cos(math.radians(45)), math.sin(math.radians(45))])
    pts.append(end.tolist())
    target = [[0, 0], [2, 0], (np.array([2, 0]) + 2 * np.array([math.cos(math.radians(45)),
                                                                  math.sin(math.radians(45))])).tolist()]
    (k,) = path_error(pts, target).kinks
    assert k.traced_turn == pytest.approx(45, abs=3.0)  # the chord after the corner starts 0.15 mm early


def test_contact_onset_coincides_only_near_the_kink():
    target = [[0, 0], [2, 0], [2, 2]]
    traced = np.array([[0, 0], [0.5, 0], [1, 0], [1.5, 0], [2, 0], [2, 0.5], [2, 1], [2, 1.5], [2, 2]])
    (k,) = path_error(traced, target, onset_levels=[4]).kinks  # level 4 is the corner
    assert k.contact_onset is True and k.onset_offset == pytest.approx(0, abs=1e-12)
    assert k.onset_turn == pytest.approx(90)
    (k,) = path_error(traced, target, onset_levels=[1]).kinks  # 3/8 of the length early
    assert k.contact_onset is False and k.onset_offset == pytest.approx(-0.375)
    (k,) = path_error(traced, target, onset_levels=[]).kinks
    assert k.contact_onset is False
    assert path_error(traced, target, onset_levels=[4]).meets()["kink_at_contact"]
    # Without onset information the contact criterion, and so the whole bar, is not met.
    m = path_error(traced, target).meets()
    assert m["kink_turn"] and not m["kink_at_contact"] and not m["all"]


def _polyline(start, headings_deg, lengths):
    """Vertices of a polyline from ``start`` along segments of the given headings and lengths."""
    pts = [np.asarray(start, dtype=float)]
    for h, l in zip(headings_deg, lengths):
        pts.append(pts[-1] + l * np.array([math.cos(math.radians(h)), math.sin(math.radians(h))]))
    return np.array(pts)


def test_contact_that_starts_after_the_turn_does_not_cause_it():
    # Sharp 60 deg corner at half the length (4 mm path). An onset at the corner causes it;
    # one 0.2 mm (5 %) after it, within the onset tolerance of the stretch, starts once the
    # direction has already changed: the chords either side of it are parallel.
    traced = np.vstack([_polyline([0, 0], [0] * 20, [0.1] * 20), _polyline([2, 0], [60] * 20, [0.1] * 20)[1:]])
    target = [[0, 0], [2, 0], (2 + 2 * math.cos(math.radians(60)), 2 * math.sin(math.radians(60)))]
    at = path_error(traced, target, onset_levels=[20]).kinks[0]
    after = path_error(traced, target, onset_levels=[22]).kinks[0]
    assert at.contact_onset is True and at.onset_turn == pytest.approx(60)
    assert after.contact_onset is False and after.onset_turn == pytest.approx(0, abs=1e-9)
    assert after.onset_offset == pytest.approx(0.05)
    # A contact whose chords turn the other way (a kink of the opposite sign) is no cause either.
    mirrored = traced * [1, -1]
    k = path_error(mirrored, target, onset_levels=[20]).kinks[0]
    assert k.onset_turn == pytest.approx(-60) and k.contact_onset is False


def test_arc_drawn_with_many_vertices_is_a_curved_leg_not_kinks():
    # A 60 deg arc of radius 3 mm drawn with 12 segments turns 5 deg at each vertex: no kink.
    # Its chord is within the Hausdorff bar (sagitta 3 (1 - cos 30 deg) = 0.40 mm of 3.14 mm)
    # and the initial direction (27 deg) within 30 deg, but it does not turn: the leg criterion
    # (net turn 60 - 2 * 2.5 * ... measured by the same chords on both) fails it.
    th = np.radians(np.linspace(-90, -30, 13))
    arc = np.column_stack([3 * np.cos(th), 3 * np.sin(th) + 3])
    chord = path_error(arc[[0, -1]], arc, onset_levels=[])
    assert chord.kinks == () and chord.hausdorff_rel < 0.30 and abs(chord.direction_error) < 30
    (leg,) = chord.legs
    assert leg.traced_turn == pytest.approx(0, abs=1e-9) and leg.target_turn > 45
    assert not chord.meets()["legs"] and not chord.meets()["all"]
    # The arc itself passes; so does a finer drawing of the same arc.
    assert path_error(arc, arc, onset_levels=[]).meets()["all"]
    th = np.radians(np.linspace(-90, -30, 121))
    fine = np.column_stack([3 * np.cos(th), 3 * np.sin(th) + 3])
    e = path_error(fine, arc, onset_levels=[])
    # The coarse drawing's turning function is a staircase of 5 deg steps about the fine one's
    # ramp: RMS 5 / sqrt(12) = 1.44 deg.
    assert e.kinks == () and e.meets()["all"] and e.turning_rms == pytest.approx(5 / math.sqrt(12), rel=0.1)


def test_corner_drawn_with_three_vertices_is_one_kink():
    # 45 deg turned in three 15 deg steps 0.05 mm apart on a 4.1 mm path (the turning vertices
    # span 0.1 mm): one kink of 45 deg,
    # which a path with the sharp corner at the same place traces (near-perfectly).
    drawn = _polyline([0, 0], [0, 15, 30, 45], [2.0, 0.05, 0.05, 2.0])
    (kink,) = target_kinks(drawn)
    assert kink.turn == pytest.approx(45) and kink.end - kink.start == pytest.approx(0.1 / 4.1, rel=1e-6)
    sharp = _polyline([0, 0], [0, 45], [2.05, 2.05])
    e = path_error(sharp, drawn, onset_levels=[1])
    (k,) = e.kinks
    assert abs(k.turn_error) < 1.0 and k.contact_onset is True and e.meets()["all"]


def test_corner_between_curved_legs_is_measured_alike_on_both_paths():
    # Legs that are arcs (each turning 20 deg over 2 mm) meet at a sharp 50 deg corner: one
    # kink; the traced copy passes every criterion, a copy without the corner fails the kink.
    first = _polyline([0, 0], np.linspace(0, 20, 20), [0.1] * 20)
    second = _polyline(first[-1], 70 + np.linspace(0, 20, 20), [0.1] * 20)
    target = np.vstack([first, second[1:]])
    (kink,) = target_kinks(target)
    # The corner and the arc steps within half a stretch (0.0975 mm) of it: 50 deg plus at most
    # one 20/19 deg step on each side (the neighbours are 0.1 mm away, the rule's round-off edge).
    assert 50 - 1e-9 <= kink.turn <= 50 + 2 * 20 / 19 + 1e-9
    e = path_error(target, target, onset_levels=[20])
    assert e.meets()["all"] and all(leg.turn_error == pytest.approx(0, abs=1e-9) for leg in e.legs)
    smooth = np.vstack([first, _polyline(first[-1], 20 + np.linspace(0, 20, 20), [0.1] * 20)[1:]])
    m = path_error(smooth, target, onset_levels=[20]).meets()
    assert not m["kink_turn"] and not m["all"]


def test_turning_distance_against_hand_values():
    # A straight path against an L of equal legs: the turning functions differ by 0 on the
    # first half and by 90 deg on the second, RMS 90 / sqrt(2) (up to the resampled corner).
    e = path_error([[0, 0], [4, 0]], [[0, 0], [2, 0], [2, 2]])
    assert e.turning_rms == pytest.approx(90 / math.sqrt(2), rel=0.01)
    # A rotated copy differs by its rotation everywhere.
    assert path_error(rot([[0, 0], [2, 0], [2, 2]], 25), [[0, 0], [2, 0], [2, 2]]).turning_rms == pytest.approx(25)


def test_two_kink_target_turns_each_kink():
    target = [[0, 0], [1.5, 0], [1.5 + 1.5 / math.sqrt(2), 1.5 / math.sqrt(2)],
              [1.5 + 1.5 / math.sqrt(2) + 2, 1.5 / math.sqrt(2)]]
    e = path_error(target, target)
    assert [round(k.target_turn) for k in e.kinks] == [45, -45]
    assert all(abs(k.turn_error) < 1e-9 for k in e.kinks)


def test_port_that_does_not_move():
    # Hausdorff = farthest target point from the port; direction 180 (worst); no turns.
    e = path_error([[5, 5], [5, 5]], [[0, 0], [3, 0], [3, 4]])
    assert e.degenerate and e.hausdorff == pytest.approx(5.0) and e.length_ratio == 0
    assert e.direction_error == 180 and math.isnan(e.kinks[0].traced_turn)
    assert not e.meets()["all"]


def test_short_straight_path_does_not_turn_and_misses_the_kink_by_its_distance():
    e = path_error([[0, 0], [1, 0]], [[0, 0], [3, 0], [3, 1]])
    (k,) = e.kinks
    assert k.traced_turn == pytest.approx(0, abs=1e-9) and k.turn_error == pytest.approx(-90)
    assert k.distance == pytest.approx(2.0) and not e.meets()["kink_turn"]
    # A port that barely moves but happens to turn by the target's angle has not turned at the kink.
    tiny = path_error([[0, 0], [0.03, 0], [0.03, 0.01]], [[0, 0], [3, 0], [3, 1]])
    assert tiny.kinks[0].turn_error == pytest.approx(0, abs=1e-9) and not tiny.meets()["kink_turn"]


def test_bad_input_is_a_value_error():
    with pytest.raises(ValueError):
        path_error([[0, 0], [math.nan, 1]], [[0, 0], [1, 0]])
    with pytest.raises(ValueError):
        path_error([[0, 0], [1, 0]], [[0, 0], [0, 0]])
    with pytest.raises(ValueError):
        path_error(np.zeros((0, 2)), [[0, 0], [1, 0]])


def test_point_polyline_distance_against_hand_values():
    d = point_polyline_distance(np.array([[1, 1], [-1, 0], [3, 0], [2, -2]]), np.array([[0, 0], [2, 0], [2, 2]]))
    assert d == pytest.approx([1, 1, 1, 2])


def test_report_table_prints_the_numbers_and_the_median():
    import io

    from rich.console import Console

    from campaign.cli.report import bar_text, path_error_table

    rows = []
    for i, end in enumerate(([3.0, 0.0], [1.5, 0.0], [0.0, 3.0])):  # H/L 0, 0.5, 1.0 against (0,0)-(3,0)
        e = path_error([[0, 0], end], [[0, 0], [3, 0]])
        rows.append({"id": i, "target": "line", "path_error": {**e.as_dict(), "meets": e.meets()}})
    out = io.StringIO()
    Console(file=out, width=200).print(path_error_table(rows))
    text = out.getvalue()
    assert "median" in text and " 0.5 " in text  # the median of 0, 0.5 and 1.0
    assert bar_text(rows[0]["path_error"]["meets"]) == "✓"
    assert bar_text(rows[2]["path_error"]["meets"]) == "✗ H dir"  # same length, 90° off


def test_time_to_a_good_design_sums_the_chains_evaluation_seconds_until_the_best_reaches_it():
    from types import SimpleNamespace

    from campaign.report.summary import time_to_path_error

    target = [[0.0, 0.0], [4.0, 0.0]]
    # Best designs of steps 0, 2, 5: H/L 0.5, 0.125 (a 3.5 mm straight path), 0.05; step 3 is
    # accepted but worse than the best (after a restart) and does not count.
    accepted = [{"step": 0, "objective": 9.0, "path": np.array([[0, 0], [2.0, 0]])},
                {"step": 2, "objective": 5.0, "path": np.array([[0, 0], [3.5, 0]])},
                {"step": 3, "objective": 7.0, "path": np.array([[0, 0], [4.0, 0]])},
                {"step": 5, "objective": 1.0, "path": np.array([[0, 0], [3.8, 0]])}]
    rec = SimpleNamespace(chain_id=1, target=0, accepted=accepted)
    context = SimpleNamespace(target=lambda i: target)
    # Chain 1's evaluations of steps 0..5 take 1, 2, ... 6 s; chain 0's do not count, nor a NaN start.
    cols = {"chain": [1] * 6 + [0, 1], "step": list(range(6)) + [1, 4],
            "t_start": [0.0] * 6 + [0.0, float("nan")], "t_end": [1.0, 2, 3, 4, 5, 6, 100.0, 50.0]}
    got = time_to_path_error(rec, context, cols, thresholds=(0.15, 0.10, 0.01))
    assert got == {"0.15": 1 + 2 + 3, "0.10": 21.0, "0.01": None}
