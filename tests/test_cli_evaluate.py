"""The ``evaluate`` and ``bench`` subcommands: output, files, and bad input."""

import json

import numpy as np
import pytest

from campaign.cli import main

from helpers import config_path, pvd_levels

SMALL = config_path("scenes", "small.yaml")


def test_evaluate_json_has_the_documented_keys(capsys):
    assert main(["evaluate", SMALL, "--load", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"status", "reason", "path", "volume_fraction", "timings"} <= set(out)
    assert out["status"] == "converged"
    assert np.asarray(out["path"]).shape[1] == 2


def test_evaluate_writes_png_and_a_paraview_time_series(tmp_path, capsys):
    import meshio

    design = tmp_path / "d.yaml"
    design.write_text("masks: [[4.0, 6.0, 1.5, 0, 0]]\nload: 30\n")
    png, pvd = tmp_path / "a.png", tmp_path / "a.pvd"
    argv = ["evaluate", SMALL, "--design", str(design), "--png", str(png), "--vtu", str(pvd), "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    levels = pvd_levels(pvd)
    assert [t for t, _ in levels] == out["load_factors"] and len(levels) == 11  # the small scene's 10 steps + 0
    path = np.array(out["path"])
    for (_, vtu), point in zip(levels, path):
        mesh = meshio.read(vtu)
        moved = mesh.points[:, :2] + mesh.point_data["displacement"][:, :2]
        # the output node is where the path starts; the level's path point is where it went
        node = int(np.argmin(np.linalg.norm(mesh.points[:, :2] - path[0], axis=1)))
        np.testing.assert_allclose(moved[node], point, atol=1e-9)


@pytest.mark.parametrize(
    "content, field",
    [
        ("masks: [[1, 2, 3]]\nload: 1\n", "masks[0]"),
        ("masks: []\nload: .nan\n", "load"),
        ("masks: [[1, 2, -3, 0, 0]]\nload: 1\n", "masks[0].r"),
        ("masks: [[1, 2, 3, 0.5, 0]]\nload: 1\n", "masks[0].s"),
        ("masks: []\n", "load"),
        ("masks: []\nload: 1\ncolour: red\n", "colour"),
        ("", "file"),
        ("masks: [\n", "line"),
    ],
)
def test_bad_design_files_exit_2_with_the_field_named(tmp_path, capsys, content, field):
    design = tmp_path / "bad.yaml"
    design.write_text(content)
    assert main(["evaluate", SMALL, "--design", str(design)]) == 2
    err = capsys.readouterr().err
    assert field in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"material": {"E": -1}}, "material.E"),
        ({"fidelity": {"quadrature": 4}}, "fidelity.quadrature"),
        ({"effects": {"contact": "sometimes"}}, "effects.contact"),
        ({"domain": {"cells_x": "ten"}}, "domain.cells_x"),
        ({"supports": [{"box": [100, 100, 101, 101]}]}, "supports[0].box"),
        ({"smoothing": {"passes": 3, "sweeps": 2}}, "smoothing.sweeps"),
        ({"input": {"point": [1, 2], "direction": [0, 0]}}, "input.direction"),
    ],
)
def test_bad_scene_files_exit_2_with_the_field_named(tmp_path, capsys, patch, field):
    import yaml

    with open(SMALL) as fh:
        data = yaml.safe_load(fh)
    data.update(patch)
    scene = tmp_path / "scene.yaml"
    scene.write_text(yaml.safe_dump(data))
    assert main(["evaluate", str(scene)]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err


def test_binary_scene_file_is_refused(tmp_path, capsys):
    scene = tmp_path / "scene.yaml"
    scene.write_bytes(bytes(range(256)))
    assert main(["evaluate", str(scene)]) == 2
    assert "scene.yaml" in capsys.readouterr().err


def test_unknown_option_exits_2(capsys):
    assert main(["evaluate", SMALL, "--frobnicate"]) == 2


def test_bench_json_has_the_documented_keys(capsys):
    assert main(["bench", SMALL, "--designs", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = report["analysis"]
    assert {(r["quadrature"], r["gradient_correction"]) for r in rows} >= {(3, True), (25, False)}
    for row in rows:
        assert {"median_s", "p90_s", "newton_iterations"} <= set(row)
        assert 0 < row["median_s"] <= row["p90_s"]
    assert report["solid_newton_iteration_ms"] > 0
    if "contact" in report:
        assert report["contact"]["median_s_contact_pruned"] > 0
