"""What is exported is what was analysed: every best design of a short paper-scene campaign.

The campaign (``evaluation.rest_overlap: drop``, an initial design whose contact masks
hold discs that meet the material at rest) is run serially and under ``mpirun -n 2``.
For every chain, the files that ``ccm-campaign export`` writes are checked on their own:

* no disc of the DXF touches the material of the DXF's outline at rest, measured with
  shapely polygons (no solver code);
* ``ccm-campaign evaluate SCENE --design DESIGN``, the re-check printed in the design
  file's header, gives the stored status and the stored path (to round-off: 1e-12 mm),
  and the re-check against the store gives the stored objective.
"""

import json
import os

import numpy as np
import pytest
import yaml

from campaign.cli import evaluate as cli_evaluate
from campaign.cli import export as cli_export
from campaign.cli import run as cli_run
from campaign.service.store import HDF5Store
from helpers import config_path
from test_campaign_cli import digest_of
from test_mpi import mpirun

shapely = pytest.importorskip("shapely")


def write_campaign(directory):
    """A 2-chain, 6-step campaign of the main job's settings whose start holds resting discs."""
    from solver import Scene

    from campaign.studies.random_designs import scene_space

    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml"))
    masks = np.array(scene_space(scene).initial_design(s=1, f=0.4).masks)
    masks[::3, 2] = 0.5  # small masks: their discs sit in the material
    (directory / "initial.yaml").write_text(yaml.safe_dump({"masks": masks.tolist(), "load": 500.0}))
    data = {
        "version": 1, "name": "exported", "seed": 11, "evaluator": "solver",
        "chains": {"scenes": [config_path("scenes", "paper2016.yaml")],
                   "targets": [config_path("targets", "kink1_late_60.yaml")], "replicas": 2},
        "initial": {"file": "initial.yaml"},
        "stopping": {"steps": 6},
        "mutation": {"mode": "scaled", "probability": 0.03},
        "objective": {"preset": "designer"},
        "evaluation": {"rest_overlap": "drop"},
        "progress": {"mode": "quiet"},
        "output": str(directory / "serial.h5"),
    }
    path = directory / "campaign.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path), data["output"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    directory = tmp_path_factory.mktemp("exported")
    config, store = write_campaign(directory)
    assert cli_run.main([config, "--serial"]) == 0
    return config, store, directory


def material(polylines):
    """The material of closed outline loops (even-odd fill), as one shapely geometry."""
    from shapely.geometry import Polygon

    shape = Polygon()
    for points in polylines:
        shape = shape.symmetric_difference(Polygon(points).buffer(0))
    return shape


def dxf_geometry(path):
    """(outline loops (m, 2), discs as (x, y, r)) of an exported DXF, read with ezdxf."""
    import ezdxf

    msp = ezdxf.readfile(path).modelspace()
    loops = [np.array([(x, y) for x, y, *_ in e.get_points()]) for e in msp.query("LWPOLYLINE")]
    discs = [(e.dxf.center.x, e.dxf.center.y, e.dxf.radius, e.dxf.layer) for e in msp.query("CIRCLE")]
    return loops, discs


def header_command(design_file, what="Re-check"):
    """The re-check command in a design file's header, as an argv list (after ``evaluate``)."""
    lines = [ln for ln in open(design_file) if ln.startswith(f"# {what}: ccm-campaign evaluate ")]
    assert len(lines) == 1
    return lines[0].split("ccm-campaign evaluate ", 1)[1].split()


def evaluated_in(directory, argv, capsys):
    """``ccm-campaign evaluate ARGV --json`` run in ``directory`` (where the header's files lie)."""
    cwd = os.getcwd()
    os.chdir(directory)
    try:
        capsys.readouterr()
        assert cli_evaluate.main([*argv, "--json"]) == 0
        return json.loads(capsys.readouterr().out)
    finally:
        os.chdir(cwd)


def check_verification(rec, prefix, out, capsys):
    """The verification the store holds re-checks from the exported files, and the paths CSV holds it."""
    import csv

    assert rec.verified["step"] == rec.best["step"] and rec.verified["subcell"] == 2
    again = evaluated_in(out, header_command(prefix + "-design.yaml", "Re-check the verification"), capsys)
    assert again["status"] == rec.verified["status"] == "converged"
    np.testing.assert_allclose(np.asarray(again["path"]), rec.verified["path"], rtol=0, atol=1e-12)
    with open(prefix + "-paths.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for name, path in (("search", rec.best["path"]), ("verified subcell 2", rec.verified["path"])):
        xy = np.array([[float(r["x_mm"]), float(r["y_mm"])] for r in rows if r["path"] == name])
        np.testing.assert_array_equal(xy, np.asarray(path).reshape(-1, 2))


def check_exports(store, out, capsys):
    """Export every chain of ``store`` into ``out`` and re-check each from its files alone.

    Returns the number of discs the stored analyses left out (over all best designs).
    """
    from shapely.geometry import Point

    state = HDF5Store(store).read()
    left_out = 0
    for rec in state.chains:
        assert cli_export.main([store, "--chain", str(rec.chain_id), "--out", str(out)]) == 0
        prefix = os.path.join(out, f"chain{rec.chain_id:03d}")
        left_out += len(rec.detail["dropped_discs"])
        loops, discs = dxf_geometry(prefix + "-outline.dxf")
        solid = material(loops)
        assert solid.area > 0
        for x, y, r, layer in discs:
            gap = Point(x, y).distance(solid) - r  # 0 - r when the centre is in the material
            assert gap > 0, f"chain {rec.chain_id}: {layer} disc at ({x:.3f}, {y:.3f}) r {r:.3f} meets the material"
        argv = header_command(prefix + "-design.yaml")
        alone = evaluated_in(out, argv, capsys)  # the header names the files as they lie side by side
        compared = evaluated_in(out, [*argv, "--compare-store", store, "--chain", str(rec.chain_id)],
                                capsys)["comparison"]
        check_verification(rec, prefix, out, capsys)
        stored_status = state.chains[rec.chain_id].history["status"][
            list(rec.history["step"]).index(rec.best["step"])]
        assert alone["status"] == str(stored_status) == "converged"
        np.testing.assert_allclose(np.asarray(alone["path"]), np.asarray(rec.best["path"]), rtol=0, atol=1e-12)
        assert compared["objective"] == pytest.approx(rec.best["objective"], rel=1e-12, abs=1e-12)
    return left_out


def test_every_exported_best_design_re_checks_as_stored_serial(campaign, tmp_path, capsys):
    _, store, _ = campaign
    assert check_exports(store, tmp_path, capsys) > 0  # the case the check is about does occur


@pytest.mark.mpi
def test_every_exported_best_design_re_checks_as_stored_under_mpi(campaign, tmp_path, capsys):
    config, serial, _ = campaign
    store = str(tmp_path / "n2.h5")
    run = mpirun(2, config, "--output", store, timeout=300)
    assert run.returncode == 0, run.stderr
    assert digest_of(store, capsys) == digest_of(serial, capsys)
    assert check_exports(store, tmp_path, capsys) > 0


def test_fabrication_check_agrees_with_the_exported_outline(campaign, tmp_path, capsys):
    """Pieces and material of the check equal those of the DXF outline, measured with shapely."""
    from campaign.report.summary import ChainContext, best_fabrication

    _, store, _ = campaign
    state = HDF5Store(store).read()
    context = ChainContext(state)
    for rec in state.chains:
        check = best_fabrication(rec, context)
        for without_dead in (False, True):
            out = tmp_path / f"{rec.chain_id}-{without_dead}"
            argv = [store, "--chain", str(rec.chain_id), "--out", str(out), "--only", "dxf"]
            capsys.readouterr()
            assert cli_export.main(argv + (["--without-dead"] if without_dead else [])) == 0
            assert "fabrication check: " in capsys.readouterr().out
            solid = material(dxf_geometry(str(out / f"chain{rec.chain_id:03d}-outline.dxf"))[0])
            parts = list(getattr(solid, "geoms", [solid]))
            dead = check["roles"].get("dead", 0) if without_dead else 0
            assert len(parts) == check["pieces"] - dead
            area = check["carrying_area"] if without_dead else check["area"]
            assert solid.area == pytest.approx(area, rel=1e-9)


def test_report_holds_every_best_design_to_the_process_minimum(campaign, capsys):
    from campaign.cli import report as cli_report

    _, store, _ = campaign
    capsys.readouterr()
    assert cli_report.main([store, "--json", "--min-feature", "100"]) == 0  # no member is 100 mm thick
    chains = json.loads(capsys.readouterr().out)["chains"]
    assert chains and all(c["fabrication"]["passes"] is False for c in chains)
    assert all(c["fabrication"]["failures"][0].startswith("thinnest member") for c in chains)
    assert cli_report.main([store, "--json", "--min-feature", "1e-6"]) == 0
    assert all(c["fabrication"]["passes"] for c in json.loads(capsys.readouterr().out)["chains"])


@pytest.mark.parametrize("command", ["report", "export"])
@pytest.mark.parametrize("value", ["-0.5", "0", "nan", "inf", "thin"])
def test_bad_process_minimum_is_refused(campaign, command, value, tmp_path, capsys):
    from campaign.cli import report as cli_report

    _, store, _ = campaign
    main = cli_report.main if command == "report" else cli_export.main
    argv = [store, "--min-feature", value] + (["--out", str(tmp_path / "x")] if command == "export" else [])
    assert main(argv) == 2
    assert "--min-feature" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_report_shows_the_search_and_the_verified_path(campaign, capsys):
    """Each best design's verification is in the report: its path error measured on the verified
    path against the target, and the distance between the two paths."""
    from campaign.cli import report as cli_report
    from campaign.search.path_error import point_polyline_distance
    from campaign.search.targets import TargetPath

    _, store, _ = campaign
    state = HDF5Store(store).read()
    capsys.readouterr()
    assert cli_report.main([store, "--json"]) == 0
    chains = json.loads(capsys.readouterr().out)["chains"]
    target = TargetPath.from_yaml(config_path("targets", "kink1_late_60.yaml")).points
    for c, rec in zip(chains, state.chains):
        v = c["verification"]
        assert v["subcell"] == 2 and v["status"] == "converged" and v["current"]
        verified, search = np.asarray(rec.verified["path"]), np.asarray(rec.best["path"])
        placed = target - target[0] + verified[0]
        # Hausdorff distance of the verified path to the target, from the vertices outwards (a lower
        # bound of the sampled one the report gives, and close to it).
        lower = max(point_polyline_distance(verified, placed).max(), point_polyline_distance(placed, verified).max())
        assert lower <= v["path_error"]["hausdorff"] + 1e-12 <= 1.05 * lower + 1e-9
        gap = max(point_polyline_distance(verified, search).max(), point_polyline_distance(search, verified).max())
        assert gap <= v["search_gap"] + 1e-12 <= 1.05 * gap + 1e-9
    assert cli_report.main([store]) == 0
    assert "verified against the continuum" in capsys.readouterr().out
