"""``ccm-campaign export`` and the re-check: closed outlines of the right area, a DXF that parses, exact designs.

The outline's enclosed area is compared with the sum of the smoothed cell
areas and with volume fraction x region area (the solver's own number, from
re-analysing the exported design), within 1 %; the DXF is read back by the
small group-code parser below.
"""

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from campaign.cli import evaluate as cli_evaluate

from campaign.cli import export as cli_export

from campaign.report import export

from campaign.report import summary as report
from campaign.service.store import HDF5Store
from solver import Design, Scene, analyze
from solver.continuum import build_continuum, cell_areas
from test_report import solver_store, synthetic_store  # noqa: F401 - session fixtures shared with test_report

SVG = "{http://www.w3.org/2000/svg}"


# -- outline geometry on meshes made by hand -----------------------------------------
def test_boundary_loops_of_a_honeycomb_with_a_hole(small_scene):
    mesh = small_scene.mesh
    solid = np.ones(len(mesh.cells), dtype=bool)
    centre = np.argmin(np.hypot(*(mesh.centroids - mesh.centroids.mean(axis=0)).T))
    solid[centre] = False  # one interior cell removed: a hexagonal hole
    cells = mesh.cells[solid]
    loops = export.outline_loops(cells)
    assert len(loops) == 2 and len(loops[1]) == 6
    areas = [export.polygon_area(mesh.nodes[loop]) for loop in loops]
    assert areas[0] > 0 > areas[1]  # outer boundary counter-clockwise, hole clockwise
    assert sum(areas) == pytest.approx(cell_areas(mesh.nodes, cells).sum(), rel=1e-12)
    assert areas[1] == pytest.approx(-mesh.cell_area, rel=1e-12)
    edges = export.boundary_edges(cells)
    assert len(edges) == sum(len(loop) for loop in loops)  # every boundary edge in exactly one loop
    outline = export.outline_of(mesh.nodes, cells)
    assert len(export.without_small_holes(outline, 0.9 * mesh.cell_area).loops) == 2
    assert len(export.without_small_holes(outline, 1.1 * mesh.cell_area).loops) == 1


def test_two_pieces_give_two_counter_clockwise_loops():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    nodes = np.vstack([square, square + [3.0, 0.0]])
    cells = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    loops = export.outline_loops(cells)
    assert [export.polygon_area(nodes[loop]) for loop in loops] == [1.0, 1.0]


# -- a chain of a real-solver store ---------------------------------------------------------
@pytest.fixture(scope="module")
def exported(solver_store, tmp_path_factory):  # noqa: F811
    out = tmp_path_factory.mktemp("export")
    state = HDF5Store(solver_store).read()
    chain = min(state.chains, key=lambda r: (r.best["objective"], r.chain_id)).chain_id
    assert cli_export.main([solver_store, "--out", str(out)]) == 0  # default: the best chain
    prefix = out / f"chain{chain:03d}"
    return {"state": state, "chain": chain, "rec": state.chains[chain], "store": solver_store,
            "svg": f"{prefix}-outline.svg", "dxf": f"{prefix}-outline.dxf", "design": f"{prefix}-design.yaml",
            "scene": f"{prefix}-scene.yaml", "vtu": f"{prefix}.vtu"}


def _solid_area(ex):
    """Sum of the smoothed cell areas (mm^2) of the best design and the region area."""
    ctx = report.ChainContext(ex["state"])
    scene = ctx.scene(ex["rec"].scene)
    continuum, _ = build_continuum(scene, ex["rec"].best["masks"])
    return float(cell_areas(continuum.nodes, continuum.cells).sum()), scene.mesh.region_area


def svg_loops(path):
    """Closed polylines of the SVG's outline layer (mm, SVG coordinates) and the discs per layer."""
    root = ET.parse(path).getroot()
    assert root.get("width").endswith("mm") and root.get("height").endswith("mm")
    layers = {g.get("id"): g for g in root.findall(f"{SVG}g")}
    loops = []
    for p in layers["outline"].findall(f"{SVG}path"):
        d = p.get("d").split()
        assert d[0] == "M" and d[-1] == "Z", "every outline path is closed"
        pts = [tuple(map(float, tok.split(","))) for tok in d[1:-1] if tok != "L"]
        loops.append(np.array(pts))
    discs = {k: [(float(c.get("cx")), float(c.get("cy")), float(c.get("r"))) for c in g.findall(f"{SVG}circle")]
             for k, g in layers.items() if k != "outline"}
    return loops, discs


def test_svg_outline_is_closed_and_encloses_the_design_area(exported):
    loops, discs = svg_loops(exported["svg"])
    solid, region = _solid_area(exported)
    area = -sum(export.polygon_area(loop) for loop in loops)  # y is flipped in SVG: signs swap
    assert area == pytest.approx(solid, rel=1e-6)
    d = report.chain_summary(exported["rec"], report.ChainContext(exported["state"]))
    assert area == pytest.approx(d["volume_fraction"] * region, rel=0.01)
    assert len(discs.get("obstacles", [])) == 1 and "discs" not in discs  # the strip's scene disc only
    assert discs["obstacles"][0][2] == pytest.approx(1.2)


def parse_dxf(path):
    """A tiny R12 reader: (code, value) pairs, sections, layers, closed polylines and circles."""
    lines = open(path).read().splitlines()
    assert len(lines) % 2 == 0
    pairs = [(int(lines[i]), lines[i + 1]) for i in range(0, len(lines), 2)]
    assert pairs[-1] == (0, "EOF")
    sections, i = {}, 0
    while pairs[i] != (0, "EOF"):
        if pairs[i] == (999, pairs[i][1]):
            i += 1
            continue
        assert pairs[i] == (0, "SECTION") and pairs[i + 1][0] == 2, pairs[i]
        name, i = pairs[i + 1][1], i + 2
        body = []
        while pairs[i] != (0, "ENDSEC"):
            body.append(pairs[i])
            i += 1
        sections[name], i = body, i + 1
    assert list(sections) == ["HEADER", "TABLES", "ENTITIES"]
    header = dict(zip([v for c, v in sections["HEADER"] if c == 9],
                      [v for c, v in sections["HEADER"] if c in (1, 70)]))
    layers = [v for (c0, v0), (c, v) in zip(sections["TABLES"], sections["TABLES"][1:])
              if (c0, v0) == (0, "LAYER") and c == 2]
    return header, layers, _entities(sections["ENTITIES"])


def _entities(pairs):
    entities, current = [], None
    for code, value in pairs:
        if code == 0:
            current = {"type": value, "codes": []}
            entities.append(current)
        else:
            current["codes"].append((code, value))
    polylines, circles, k = [], [], 0
    while k < len(entities):
        e = entities[k]
        get = dict(e["codes"])
        if e["type"] == "POLYLINE":
            assert int(get[70]) & 1 == 1, "closed flag"
            verts = []
            k += 1
            while entities[k]["type"] == "VERTEX":
                v = dict(entities[k]["codes"])
                assert v[8] == get[8]
                verts.append((float(v[10]), float(v[20])))
                k += 1
            assert entities[k]["type"] == "SEQEND"
            polylines.append((get[8], np.array(verts)))
        elif e["type"] == "CIRCLE":
            circles.append((get[8], float(get[10]), float(get[20]), float(get[40])))
        else:
            raise AssertionError(f"unexpected entity {e['type']}")
        k += 1
    return polylines, circles


def test_dxf_parses_with_closed_polylines_in_mm_and_discs_on_their_layer(exported):
    header, layers, (polylines, circles) = parse_dxf(exported["dxf"])
    assert header["$ACADVER"] == "AC1009" and header["$INSUNITS"] == "4"  # R12, millimetres
    assert set(layers) == {"OUTLINE", "OBSTACLES"}
    assert polylines and all(layer == "OUTLINE" for layer, _ in polylines)
    solid, region = _solid_area(exported)
    area = sum(export.polygon_area(pts) for _, pts in polylines)
    assert area == pytest.approx(solid, rel=1e-6)
    vf = analyze(Scene.from_yaml(exported["scene"]), Design.from_yaml(exported["design"])).volume_fraction
    assert area == pytest.approx(vf * region, rel=0.01)  # the solver's own volume fraction
    assert circles == [("OBSTACLES", pytest.approx(12 * math.sqrt(3) - 3.0), pytest.approx(-1.8), 1.2)]
    svg, _ = svg_loops(exported["svg"])
    assert sorted(len(p) for _, p in polylines) == sorted(len(p) for p in svg)


def test_design_file_reads_back_exactly(exported):
    design = Design.from_yaml(exported["design"])
    best = exported["rec"].best
    assert np.array_equal(design.masks, best["masks"]) and design.load == best["load"]
    assert open(exported["scene"]).read() == exported["state"].inputs["scenes"][0][1]


def test_re_evaluating_the_exported_design_reproduces_the_stored_path(exported, capsys):
    capsys.readouterr()
    argv = [exported["scene"], "--design", exported["design"], "--json",
            "--compare-store", exported["store"], "--chain", str(exported["chain"])]
    assert cli_evaluate.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    stored = np.asarray(exported["rec"].best["path"])
    np.testing.assert_allclose(np.asarray(out["path"]), stored, rtol=0, atol=1e-12)
    c = out["comparison"]
    assert c["fidelity_changes"] == {} and c["deviation"]["by"] == "load_factor"
    assert c["deviation"]["max"] <= 1e-12 and c["deviation"]["levels"] == len(stored)
    assert c["objective"] == pytest.approx(exported["rec"].best["objective"], rel=1e-12, abs=1e-12)


def test_higher_fidelity_re_check_reports_how_far_the_path_moves(exported, capsys):
    capsys.readouterr()
    argv = ["--compare-store", exported["store"], "--chain", str(exported["chain"]),
            "--fidelity", "quadrature=25,load_steps=20"]
    assert cli_evaluate.main([*argv, "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["comparison"]
    assert c["fidelity_changes"] == {"quadrature": [12, 25], "load_steps": [10, 20]}
    assert 0 < c["deviation"]["max"] < 0.1 * c["deviation"]["reference_length"]
    assert c["deviation"]["levels"] == len(exported["rec"].best["path"])
    assert cli_evaluate.main(argv) == 0
    text = capsys.readouterr().out
    assert "quadrature 12 -> 25, load_steps 10 -> 20" in text and "path moves" in text


@pytest.mark.parametrize("argv, message", [
    (["--fidelity", "sweeps=3"], "fidelity.sweeps"),
    (["--fidelity", "quadrature=4"], "fidelity.quadrature"),
    (["--fidelity", "quadrature"], "--fidelity"),
    (["--chain", "9"], "no chain 9"),
])
def test_bad_re_check_options_exit_2(exported, capsys, argv, message):
    assert cli_evaluate.main(["--compare-store", exported["store"], *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_vtu_holds_every_load_level(exported):
    piece = ET.parse(exported["vtu"]).getroot().find("UnstructuredGrid/Piece")
    detail = exported["rec"].detail
    assert int(piece.get("NumberOfPoints")) == len(detail["nodes"])
    assert len(piece.findall("PointData/DataArray")) == len(detail["load_factors"])


def test_export_options_and_unknown_chains(solver_store, synthetic_store, tmp_path, capsys):  # noqa: F811
    assert cli_export.main([solver_store, "--chain", "1", "--out", str(tmp_path), "--only", "svg,design"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chain001-design.yaml", "chain001-outline.svg"]
    assert cli_export.main([solver_store, "--chain", "5", "--out", str(tmp_path)]) == 2
    assert "no chain 5" in capsys.readouterr().err
    assert cli_export.main([solver_store, "--only", "pdf", "--out", str(tmp_path)]) == 2
    # a synthetic store's designs still have a real outline (rebuilt from the masks)
    assert cli_export.main([synthetic_store, "--chain", "0", "--out", str(tmp_path / "s"), "--only", "dxf"]) == 0
    _, _, (polylines, _) = parse_dxf(tmp_path / "s" / "chain000-outline.dxf")
    assert polylines
