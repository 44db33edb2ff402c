"""Drawn targets: an SVG shape or a DXF polyline read as a target path (mm), checked like a point list."""

import math
import os
import re
import shutil

import ezdxf
import numpy as np
import pytest
import yaml

from campaign.cli import validate as cli_validate
from campaign.search import drawn_targets
from campaign.search.targets import MAX_POINTS, TargetPath
from campaign.service.config import chain_settings, load_config, load_target, physics_differences
from helpers import ROOT, config_path
from solver.inputs.errors import InputError

DRAWN = config_path("targets", "drawn")


def svg(body, root='width="10mm" height="10mm" viewBox="0 0 10 10"'):
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<svg xmlns="http://www.w3.org/2000/svg" {root}>\n{body}\n</svg>\n'


def drawn(tmp_path, text, name="d.svg", **drawing):
    """A target file naming a drawing ``name`` with ``text`` (str or bytes); returns its path."""
    picture = tmp_path / name
    picture.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    target = tmp_path / "t.yaml"
    target.write_text(yaml.safe_dump({"drawing": {"file": name, **drawing}, "note": "drawn"}))
    return str(target)


def dxf(tmp_path, add, name="d.dxf", version="R2000", insunits=4, **drawing):
    """A target file naming a DXF written by ezdxf; ``add(msp)`` draws the entities."""
    doc = ezdxf.new(version)
    doc.header["$INSUNITS"] = insunits
    add(doc.modelspace())
    doc.saveas(tmp_path / name)
    return drawn(tmp_path, (tmp_path / name).read_bytes(), name, **drawing)


def chords(points):
    return np.hypot(*np.diff(points, axis=0).T)


# -- SVG ------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [
    '<path d="M 3 9 L 5 9 L 6.5 7.25 V 4" fill="none"/>',
    '<path d="m 3 9 h 2 l 1.5 -1.75 v -3.25"/>',
    '<polyline points="3,9 5,9 6.5,7.25 6.5,4"/>',
    '<g transform="translate(1 2)"><polyline points="2,7 4,7 5.5,5.25 5.5,2"/></g>',
])
def test_svg_vertices_read_back_translated_and_flipped(tmp_path, shape):
    t = TargetPath.from_yaml(drawn(tmp_path, svg(shape)))
    # SVG y points down: (x, y) -> (x - 3, 9 - y)
    assert np.allclose(t.points, [[0, 0], [2, 0], [3.5, 1.75], [3.5, 5]], rtol=0, atol=1e-9)
    assert t.name == "t" and t.note == "drawn"


def test_svg_line_element_and_scale_and_transforms(tmp_path):
    t = TargetPath.from_yaml(drawn(tmp_path, svg('<line x1="1" y1="1" x2="4" y2="5"/>'), scale=0.5))
    assert np.allclose(t.points, [[0, 0], [1.5, -2.0]], rtol=0, atol=1e-12)
    # A px drawing (96 px per inch) and a transform on the element itself.
    px = svg('<path transform="scale(2)" d="M 0 0 L 48 0"/>', root='viewBox="0 0 200 200"')
    t = TargetPath.from_yaml(drawn(tmp_path, px, scale=25.4 / 96))
    assert np.allclose(t.points, [[0, 0], [25.4, 0]], rtol=0, atol=1e-9)


def test_svg_circular_arc_is_sampled_by_arc_length_on_the_circle(tmp_path):
    # A half circle of radius 2 mm from (1, 5) to (5, 5), sweep 1: over the top of the page picture.
    t = TargetPath.from_yaml(drawn(tmp_path, svg('<path d="M 1 5 A 2 2 0 0 1 5 5"/>'), spacing=0.1))
    n = math.ceil(math.pi * 2 / 0.1)
    assert len(t.points) == n + 1
    assert np.allclose(t.points[[0, -1]], [[0, 0], [4, 0]], rtol=0, atol=1e-12)  # both ends exact
    radius = np.hypot(t.points[:, 0] - 2, t.points[:, 1])
    assert np.abs(radius - 2).max() < 1e-9  # on the analytic circle
    assert t.points[1:-1, 1].min() > 0  # drawn above its chord on the page, so above it in the target
    step = chords(t.points)
    piece = 2 * math.pi / n  # equal arc length, at most the spacing
    assert np.allclose(step, 2 * 2 * math.sin(piece / 2 / 2), rtol=1e-9, atol=0) and step.max() <= 0.1


def test_svg_elliptical_arc_and_bezier_curves_are_spaced_evenly(tmp_path):
    t = TargetPath.from_yaml(drawn(tmp_path, svg('<path d="M 0 5 A 3 1.5 0 0 0 6 5"/>'), spacing=0.05))
    x, y = t.points.T
    assert np.abs(((x - 3) / 3) ** 2 + (y / 1.5) ** 2 - 1).max() < 1e-9  # on the ellipse (below, flipped)
    step = chords(t.points)
    assert step.max() <= 0.05 and step.min() > 0.995 * step.max()  # equal arc length up to chord error
    t = TargetPath.from_yaml(drawn(tmp_path, svg('<path d="M 0 5 C 2 0 4 10 6 5 Q 7 3 8 5"/>'), spacing=0.05))
    step = chords(t.points)
    assert np.allclose(t.points[-1], [8, 0], atol=1e-12) and step.max() <= 0.05 and step.min() > 0.96 * 0.05


def test_the_kink_corner_is_kept_as_a_sample(tmp_path):
    # 2 mm straight, a 45 deg kink, then a quarter arc: the corner at (2, 0) is a sample, exactly.
    body = '<path d="M 0 5 L 2 5 L 3 4 A 1.4142135623730951 1.4142135623730951 0 0 1 5 4"/>'
    t = TargetPath.from_yaml(drawn(tmp_path, svg(body), spacing=0.02))
    assert np.array_equal(t.points[:3], [[0, 0], [2, 0], [3, 1]])
    seg = np.diff(t.points[:3], axis=0)
    turn = np.degrees(np.diff(np.arctan2(seg[:, 1], seg[:, 0])))
    assert np.isclose(turn[0], 45.0)  # still a 45 deg kink, not rounded off
    assert np.abs(np.hypot(t.points[2:, 0] - 4, t.points[2:, 1]) - math.sqrt(2)).max() < 1e-9


def test_svg_id_selects_one_of_several_shapes(tmp_path):
    body = '<circle id="port" cx="1" cy="1" r="0.2"/>\n<path id="target" d="M 1 1 L 3 1"/>'
    t = TargetPath.from_yaml(drawn(tmp_path, svg(body), id="target"))
    assert np.allclose(t.points, [[0, 0], [2, 0]])


# -- DXF ------------------------------------------------------------------------------
def test_dxf_lwpolyline_bulge_arc_is_on_the_circle(tmp_path):
    def add(msp):  # 2 mm along +x, then a clockwise quarter circle of radius 1 (bulge -tan(22.5 deg))
        msp.add_lwpolyline([(5, 5, 0), (7, 5, -math.tan(math.pi / 8)), (8, 4, 0)], format="xyb")

    t = TargetPath.from_yaml(dxf(tmp_path, add, spacing=0.04))
    p = t.points
    assert np.array_equal(p[:2], [[0, 0], [2, 0]]) and np.allclose(p[-1], [3, -1], rtol=0, atol=1e-12)
    assert np.abs(np.hypot(p[1:, 0] - 2, p[1:, 1] + 1) - 1).max() < 1e-12  # centre (2, -1), radius 1
    n = math.ceil(math.pi / 2 / 0.04)
    assert len(p) == n + 2
    assert np.allclose(chords(p[1:]), 2 * math.sin(math.pi / 4 / n), rtol=1e-9, atol=0)
    assert p[2:-1, 1].max() < 0 and p[2:-1, 0].max() < 3  # clockwise: below the start tangent


def test_dxf_polyline_spline_units_and_mirrored_extrusion(tmp_path):
    def add_2d(msp):
        msp.add_polyline2d([(0, 0, 0, 0, 1.0), (2, 0, 0, 0, 0)], format="xyseb")  # a half circle, ccw

    p = TargetPath.from_yaml(dxf(tmp_path, add_2d, spacing=0.1)).points
    assert np.abs(np.hypot(p[:, 0] - 1, p[:, 1]) - 1).max() < 1e-12 and p[1:-1, 1].max() < 0

    p = TargetPath.from_yaml(dxf(tmp_path, lambda m: m.add_polyline3d([(1, 1, 3), (2, 1, 5), (2, 3, 0)]))).points
    assert np.array_equal(p, [[0, 0], [1, 0], [1, 2]])  # z dropped

    # Inches declared in the header are converted; an explicit scale wins.
    inch = lambda m: m.add_lwpolyline([(0, 0), (1, 0), (1, 1)])  # noqa: E731
    assert np.allclose(TargetPath.from_yaml(dxf(tmp_path, inch, insunits=1)).points[-1], [25.4, 25.4])
    assert np.allclose(TargetPath.from_yaml(dxf(tmp_path, inch, insunits=1, scale=2)).points[-1], [2, 2])
    # The spacing stays in mm in a drawing in inches: a half circle of 1 in diameter is 39.9 mm long.
    arc = lambda m: m.add_lwpolyline([(0, 0, 1.0), (1, 0, 0)], format="xyb")  # noqa: E731
    p = TargetPath.from_yaml(dxf(tmp_path, arc, insunits=1, spacing=0.5)).points
    assert len(p) == math.ceil(25.4 * math.pi / 2 / 0.5) + 1 and chords(p).max() <= 0.5

    # A polyline drawn seen from below (extrusion -z) has its x mirrored in world coordinates.
    mirror = lambda m: m.add_lwpolyline([(0, 0), (1, 0), (1, 1)], dxfattribs={"extrusion": (0, 0, -1)})  # noqa: E731
    assert np.allclose(TargetPath.from_yaml(dxf(tmp_path, mirror)).points, [[0, 0], [-1, 0], [-1, 1]])

    fit = [(0, 0), (1, 1), (2, 0), (3, 1)]
    p = TargetPath.from_yaml(dxf(tmp_path, lambda m: m.add_spline(fit_points=fit), spacing=0.05)).points
    step = chords(p)
    assert np.allclose(p[[0, -1]], [[0, 0], [3, 1]], rtol=0, atol=1e-9)
    assert step.max() <= 0.05 * (1 + 1e-3) and step.min() > 0.98 * step.max()


def test_dxf_layer_selects_the_polyline(tmp_path):
    def add(msp):
        msp.add_lwpolyline([(0, 0), (5, 0), (5, 5)], close=True, dxfattribs={"layer": "OUTLINE"})
        msp.add_lwpolyline([(1, 1), (2, 1)], dxfattribs={"layer": "Target"})
        msp.add_line((0, 0), (9, 9), dxfattribs={"layer": "Target"})  # lines are reference geometry

    t = TargetPath.from_yaml(dxf(tmp_path, add, layer="TARGET"))  # DXF layer names ignore case
    assert np.allclose(t.points, [[0, 0], [1, 0]])


# -- errors ---------------------------------------------------------------------------
TWO = '<path d="M 0 0 L 1 0"/><path d="M 0 2 L 1 2"/>'
SVG_ERRORS = [
    ({"spacing": 0}, svg(TWO), "drawing.spacing", "must be >"),
    ({"spacing": "fine"}, svg(TWO), "drawing.spacing", "must be a number"),
    ({"scale": -1}, svg(TWO), "drawing.scale", "must be >"),
    ({"layer": "T"}, svg(TWO), "drawing.layer", "applies to .dxf"),
    ({"id": 3}, svg(TWO), "drawing.id", "non-empty name"),
    ({"colour": "red"}, svg(TWO), "drawing.colour", "unknown key"),
    ({}, svg(TWO), "drawing.id", "holds 2 shapes"),
    ({"id": "nope"}, svg('<path id="a" d="M 0 0 L 1 0"/>'), "drawing.id", "no shape with id 'nope'"),
    ({}, svg(""), "drawing.file", "holds no shape"),
    ({}, '<svg><path d="M 0 0 L 1 0"/></svg>', "drawing.file", "in the namespace"),
    ({}, "<svg><path", "drawing.file", "cannot read as SVG"),
    ({}, svg('<path d="M 0 0 L x 1"/>'), "drawing.file", "cannot read as SVG"),
    ({}, svg('<polyline points="0,0 1,1 2"/>'), "drawing.file", "pairs of numbers"),
    ({}, svg('<g transform="twist(3)"><path d="M 0 0 L 1 0"/></g>'), "drawing.file", "transform"),
    ({}, svg('<path d="M 0 0 L 1 0 L 1 1 Z"/>'), "drawing.file", "is closed"),
    ({}, svg('<polygon points="0,0 1,0 1,1"/>'), "drawing.file", "is closed"),
    ({"id": "r"}, svg(f'<rect id="r" width="1" height="1"/>{TWO}'), "drawing.file", "is closed"),
    ({}, svg('<path d="M 0 0 L 1 0 M 3 3 L 4 4"/>'), "drawing.file", "separate pieces"),
    ({}, svg('<path d=""/>'), "drawing.file", "no segments"),
    ({}, svg('<path d="M 0 0 L 0 0"/>'), "drawing.points", "degenerate"),
    ({}, svg('<path d="M 0 0 L 1e999 0"/>'), "drawing.points[1].x", "finite"),
    ({"scale": 1000}, svg('<path d="M 0 0 L 2 0"/>'), "drawing.points[1].x", "within"),
    ({}, svg('<path d="M 0 0 L 2 0 L 1 0"/>'), "drawing.points[1]", "reverses"),
    ({"spacing": 1e-5}, svg('<path d="M 0 0 A 5 5 0 0 1 10 0"/>'), "drawing.spacing", f"{MAX_POINTS}"),
    ({}, "caf\xe9".encode("latin-1"), "drawing.file", "not UTF-8"),
]


@pytest.mark.parametrize("drawing, text, field, problem", SVG_ERRORS, ids=[f"{e[2]}-{i}" for i, e in
                                                                      enumerate(SVG_ERRORS)])
def test_svg_errors_name_the_field_and_the_target_file(tmp_path, drawing, text, field, problem):
    target = drawn(tmp_path, text, **drawing)
    with pytest.raises(InputError) as err:
        TargetPath.from_yaml(target)
    assert err.value.field == field and problem in err.value.problem and err.value.source == target


def _two(msp):
    msp.add_lwpolyline([(0, 0), (1, 0)])
    msp.add_lwpolyline([(0, 1), (1, 1)])


DXF_ERRORS = [
    ({}, _two, "drawing.layer", "2 paths in the model space"),
    ({"layer": "0"}, _two, "drawing.layer", "2 paths in layer '0'"),
    ({"layer": "T"}, _two, "drawing.layer", "no LWPOLYLINE"),
    ({}, lambda m: m.add_line((0, 0), (1, 0)), "drawing.file", "not joined"),
    ({}, lambda m: m.add_lwpolyline([(0, 0), (1, 0), (1, 1)], close=True), "drawing.file", "is closed"),
    ({}, lambda m: setattr(m.add_spline(fit_points=[(0, 0), (1, 1), (2, 0)]), "closed", True), "drawing.file",
     "is closed"),
    ({}, lambda m: m.add_lwpolyline([(0, 0), (1, 0)], dxfattribs={"extrusion": (1, 0, 0)}), "drawing.file",
     "x-y plane"),
    ({"id": "x"}, _two, "drawing.id", "applies to .svg"),
    ({}, lambda m: m.add_lwpolyline([(0, 0), (0, 0)]), "drawing.points", "degenerate"),
]


@pytest.mark.parametrize("drawing, add, field, problem", DXF_ERRORS, ids=[f"{e[2]}-{i}" for i, e in
                                                                      enumerate(DXF_ERRORS)])
def test_dxf_errors_name_the_field_and_the_target_file(tmp_path, drawing, add, field, problem):
    target = dxf(tmp_path, add, **drawing)
    with pytest.raises(InputError) as err:
        TargetPath.from_yaml(target)
    assert err.value.field == field and problem in err.value.problem and err.value.source == target


def test_dxf_file_errors(tmp_path):
    cases = [("0\nSECTION\n2\nENTITIES\n", "cannot read as DXF"), ("hello\n", "cannot read as DXF"),
             (b"AutoCAD Binary DXF\r\n\x1a\x00", "is binary")]
    for text, problem in cases:
        target = drawn(tmp_path, text, "d.dxf")
        with pytest.raises(InputError, match=problem) as err:
            TargetPath.from_yaml(target)
        assert err.value.field == "drawing.file" and err.value.source == target
    with pytest.raises(InputError, match=r"\$INSUNITS = 8") as err:
        TargetPath.from_yaml(dxf(tmp_path, lambda m: m.add_lwpolyline([(0, 0), (1, 0)]), insunits=8))
    assert err.value.field == "drawing.scale"


@pytest.mark.parametrize("data, field, problem", [
    ({"drawing": {"file": "missing.svg"}}, "drawing.file", "file not found"),
    ({"drawing": {"file": "kink.png"}}, "drawing.file", "must end in .svg or .dxf"),
    ({"drawing": {"file": 3}}, "drawing.file", "must be a file name"),
    ({"drawing": {"spacing": 0.1}}, "drawing.file", "missing"),
    ({"drawing": "kink.svg"}, "drawing", "must be a mapping"),
    ({"drawing": {"file": "k.svg"}, "points": [[0, 0], [1, 0]]}, "drawing", "not both"),
    ({"drawing": {"file": "k.svg"}, "colour": "red"}, "colour", "unknown key"),
])
def test_target_mapping_errors(tmp_path, data, field, problem):
    target = str(tmp_path / "t.yaml")
    with pytest.raises(InputError) as err:
        TargetPath.from_mapping(data, source=target)
    assert err.value.field == field and problem in err.value.problem and err.value.source == target


def test_sample_count_is_checked_before_sampling():
    with pytest.raises(InputError, match="more than"):
        drawn_targets.piece_counts([1.0], [True], 1e-300, MAX_POINTS, "t.yaml")  # would be 1e300 samples
    assert list(drawn_targets.piece_counts([0.3, 0.3, 0.0, np.inf], [True, False, True, True], 0.1, 100)) == [
        3, 1, 1, 1]
    assert list(drawn_targets.piece_counts(np.ones(200), np.zeros(200, bool), 0.1, 100)) == [1] * 200


# -- the shipped examples -----------------------------------------------------------------
def test_shipped_svg_example_matches_its_point_list_twin():
    t = TargetPath.from_yaml(os.path.join(DRAWN, "kink1_mid_45_drawn.yaml"))
    twin = TargetPath.from_yaml(config_path("targets", "kink1_mid_45.yaml"))
    assert t.points.shape == twin.points.shape and np.abs(t.points - twin.points).max() < 1e-9
    assert len(t.note) > 40


def test_shipped_dxf_example_is_a_straight_leg_and_a_quarter_circle():
    t = TargetPath.from_yaml(os.path.join(DRAWN, "turn90_drawn.yaml"))
    p = t.points
    assert np.array_equal(p[:2], [[0, 0], [2, 0]]) and np.allclose(p[-1], [3, 1], rtol=0, atol=1e-12)
    assert np.abs(np.hypot(p[1:, 0] - 2, p[1:, 1] - 1) - 1).max() < 1e-12
    assert chords(p[1:]).max() <= 0.05 and math.isclose(t.length, 2 + math.pi / 2, rel_tol=1e-3)


# -- campaigns ------------------------------------------------------------------------------
def campaign(tmp_path, target, evaluator="synthetic"):
    text = f"""
version: 1
evaluator: {evaluator}
chains:
  scenes: [{config_path("scenes", "small.yaml")}]
  targets: [{target}]
stopping: {{steps: 5}}
"""
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return str(path)


def copy_example(tmp_path, stem, drawing):
    for name in (f"{stem}.yaml", drawing):
        shutil.copy(os.path.join(DRAWN, name), tmp_path / name)
    return str(tmp_path / f"{stem}.yaml")


def test_campaign_with_a_drawn_target_carries_the_drawing(tmp_path, capsys):
    target = copy_example(tmp_path, "kink1_mid_45_drawn", "kink1_mid_45_drawn.svg")
    config = load_config(campaign(tmp_path, target, "solver"))  # validate builds the solver's targets too
    picture = str(tmp_path / "kink1_mid_45_drawn.svg")
    assert config.data["chains"]["targets"] == [target] and picture in config.files
    settings = chain_settings(config)
    twin = TargetPath.from_yaml(config_path("targets", "kink1_mid_45.yaml"))
    assert np.abs(settings.targets[0].points - twin.points).max() < 1e-9
    assert cli_validate.main([config.source]) == 0, capsys.readouterr().err

    os.remove(picture)  # workers build their targets from the carried text, not from the disk
    assert np.array_equal(load_target(config, target).points, settings.targets[0].points)


def test_a_changed_drawing_changes_the_campaign_identity(tmp_path):
    target = copy_example(tmp_path, "kink1_mid_45_drawn", "kink1_mid_45_drawn.svg")
    before = load_config(campaign(tmp_path, target))
    picture = tmp_path / "kink1_mid_45_drawn.svg"
    picture.write_text(picture.read_text().replace("4.586 4.586", "4.5 4.6"))
    after = load_config(campaign(tmp_path, target))
    assert physics_differences(before.physics(), after.physics()) == ["chains.targets"]
    # A point-list target keeps the identity it always had: the hash of its text.
    plain = load_config(campaign(tmp_path, config_path("targets", "kink1_mid_45.yaml")))
    import hashlib

    text = open(config_path("targets", "kink1_mid_45.yaml"), encoding="utf-8").read()
    assert plain.physics()["chains"]["targets"] == [hashlib.sha256(text.encode("utf-8")).hexdigest()]


def test_campaign_errors_of_drawn_targets_exit_2_with_one_line(tmp_path, capsys):
    target = copy_example(tmp_path, "turn90_drawn", "turn90_drawn.dxf")
    os.remove(tmp_path / "turn90_drawn.dxf")
    path = campaign(tmp_path, target)
    with pytest.raises(InputError) as err:
        load_config(path)
    assert err.value.field == "drawing.file" and err.value.source == target
    assert cli_validate.main([path]) == 2
    out = capsys.readouterr().err
    assert out.count("\n") == 1 and "drawing.file" in out and target in out and "Traceback" not in out

    bare = campaign(tmp_path, os.path.join(DRAWN, "kink1_mid_45_drawn.svg"))
    with pytest.raises(InputError, match="drawing: {file: NAME}") as err:
        load_config(bare)
    assert err.value.field == "chains.targets[0]" and err.value.source == bare

    (tmp_path / "bad.svg").write_text(svg('<path d="M 0 0 L 1 0 Z"/>'))
    (tmp_path / "bad.yaml").write_text("drawing: {file: bad.svg}\n")
    path = campaign(tmp_path, str(tmp_path / "bad.yaml"))
    assert cli_validate.main([path]) == 2
    out = capsys.readouterr().err
    assert out.count("\n") == 1 and "drawing.file" in out and "is closed" in out


def test_every_drawing_key_is_documented():
    doc = open(os.path.join(ROOT, "docs", "campaign.md"), encoding="utf-8").read()
    for key in drawn_targets.KEYS:
        assert re.search(rf"`drawing\.{key}`", doc), f"docs/campaign.md does not document `drawing.{key}`"


def test_report_reads_a_drawn_target_from_the_store(tmp_path, capsys):
    """The drawing travels in the store: the report of a campaign whose SVG is gone still
    measures the best path against the drawn target."""
    import json

    from campaign.cli import report as cli_report
    from campaign.cli import run as cli_run

    target = copy_example(tmp_path, "kink1_mid_45_drawn", "kink1_mid_45_drawn.svg")
    path = campaign(tmp_path, target)
    store = str(tmp_path / "drawn.h5")
    assert cli_run.main([path, "--serial", "--output", store]) == 0
    os.remove(tmp_path / "kink1_mid_45_drawn.svg")
    capsys.readouterr()
    assert cli_report.main([store, "--chain", "0", "--json"]) == 0
    details = json.loads(capsys.readouterr().out)
    twin = TargetPath.from_yaml(config_path("targets", "kink1_mid_45.yaml"))
    assert details["target_length"] == pytest.approx(np.linalg.norm(np.diff(twin.points, axis=0), axis=1).sum(),
                                                     rel=1e-9)
