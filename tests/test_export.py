"""``ccm-campaign export`` and the re-check: closed outlines of the right area, files the ecosystem reads, exact designs.

The outline's enclosed area is compared with the sum of the smoothed cell
areas and with volume fraction x region area (the solver's own number, from
re-analysing the exported design), within 1 %. The DXF is read back and audited
with ezdxf, every level of the ParaView time series with meshio (the ``.pvd``
index with ElementTree), the SVG with ElementTree.
"""

import json
import math
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from campaign.cli import evaluate as cli_evaluate

from campaign.cli import export as cli_export

from campaign.report import export

from campaign.report import summary as report
from campaign.service.store import HDF5Store
from solver import Design, Scene, analyze
from solver.geometry.continuum import build_continuum, cell_areas
from helpers import pvd_levels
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
            "scene": f"{prefix}-scene.yaml", "pvd": f"{prefix}.pvd"}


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


def read_dxf(path):
    """(document, audit) of a DXF read with ezdxf; the audit must find nothing to fix."""
    import ezdxf

    doc = ezdxf.readfile(path)
    auditor = doc.audit()
    assert not auditor.has_errors and not auditor.has_fixes, [str(e) for e in auditor.errors + auditor.fixes]
    return doc


def dxf_outline(doc):
    """Closed polylines (layer, (m, 2) points in mm) and circles (layer, x, y, r) of the model space."""
    msp = doc.modelspace()
    assert {e.dxftype() for e in msp} <= {"LWPOLYLINE", "CIRCLE"}
    polylines = []
    for e in msp.query("LWPOLYLINE"):
        assert e.closed, "every outline polyline is closed"
        polylines.append((e.dxf.layer, np.array([(x, y) for x, y, *_ in e.get_points()])))
    circles = [(e.dxf.layer, e.dxf.center.x, e.dxf.center.y, e.dxf.radius) for e in msp.query("CIRCLE")]
    return polylines, circles


def test_dxf_is_audit_clean_with_closed_polylines_in_mm_and_discs_on_their_layer(exported):
    doc = read_dxf(exported["dxf"])
    assert doc.header["$INSUNITS"] == 4  # millimetres
    assert {layer.dxf.name for layer in doc.layers} >= {"OUTLINE", "OBSTACLES"}
    polylines, circles = dxf_outline(doc)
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


def test_paraview_series_has_one_step_per_converged_level_that_meshio_reads(exported):
    import meshio

    levels = pvd_levels(exported["pvd"])
    with h5py.File(exported["store"], "r", locking=False) as f:
        (g,) = [f["chains"][n] for n in f["chains"] if int(f["chains"][n].attrs["chain_id"]) == exported["chain"]]
        nodes, cells = g["detail/nodes"][()], g["detail/cells"][()]
        displacements, factors = g["detail/displacements"][()], g["detail/load_factors"][()]
    assert [t for t, _ in levels] == list(factors) and len(levels) >= 2
    assert all(b > a for a, b in zip(factors, factors[1:]))  # ParaView plays increasing times
    for (_, vtu), u in zip(levels, displacements):
        mesh = meshio.read(vtu)
        np.testing.assert_array_equal(mesh.points[:, :2], nodes)
        assert np.all(mesh.points[:, 2] == 0.0)
        (block,) = mesh.cells
        assert block.type == "polygon" and np.array_equal(block.data, cells)
        np.testing.assert_array_equal(mesh.point_data["displacement"][:, :2], u)


def test_export_options_and_unknown_chains(solver_store, synthetic_store, tmp_path, capsys):  # noqa: F811
    assert cli_export.main([solver_store, "--chain", "1", "--out", str(tmp_path), "--only", "svg,design"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chain001-design.yaml", "chain001-outline.svg"]
    assert cli_export.main([solver_store, "--chain", "5", "--out", str(tmp_path)]) == 2
    assert "no chain 5" in capsys.readouterr().err
    assert cli_export.main([solver_store, "--only", "pdf", "--out", str(tmp_path)]) == 2
    # a synthetic store's designs still have a real outline (rebuilt from the masks)
    assert cli_export.main([synthetic_store, "--chain", "0", "--out", str(tmp_path / "s"), "--only", "dxf"]) == 0
    polylines, _ = dxf_outline(read_dxf(tmp_path / "s" / "chain000-outline.dxf"))
    assert polylines
