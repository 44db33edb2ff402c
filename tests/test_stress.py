"""Random sweep (``ccm-campaign stress``) and the seeded design families behind it."""

import json

import numpy as np
import pytest

from solver import Design, Result, Status

from campaign.cli.stress import main as stress_main
from campaign.studies.random_designs import KINDS, draw, mutants, samples, scene_space
from campaign.studies.stress import markdown, report, run_sweep, soundness, status_histogram

from helpers import config_path


@pytest.fixture(scope="module")
def space(small_scene):
    return scene_space(small_scene)


def test_every_family_draws_designs_inside_the_space(space):
    lo, hi = space.column_bounds
    for kind in KINDS:
        for index in range(20):
            d = draw(space, kind, 3, index)
            assert np.all(d.masks >= lo) and np.all(d.masks <= hi), kind
            assert set(np.unique(d.masks[:, 3])) <= {0.0, 1.0}
            assert space.load[0] <= d.load <= space.load[1]


def test_draws_are_reproducible_one_by_one(space):
    long = samples(space, 40, 11)
    short = samples(space, 10, 11)
    assert [s.label for s in short] == [s.label for s in long[:10]]
    for a, b in zip(short, long):
        assert np.array_equal(a.design.masks, b.design.masks) and a.design.load == b.design.load
    again = draw(space, long[17].kind, 11, long[17].index)
    assert np.array_equal(again.masks, long[17].design.masks)
    other = samples(space, 10, 12)
    assert any(not np.array_equal(a.design.masks, b.design.masks) for a, b in zip(short, other))


def test_mutants_differ_from_their_parent(space):
    parent = space.initial_design()
    children = mutants(space, parent, 5, 4)
    assert len(children) == 4
    for child in children:
        assert not (np.array_equal(child.masks, parent.masks) and child.load == parent.load)


def test_soundness_flags_what_must_never_happen():
    nan_path = Result(Status.NOT_CONVERGED, "x", path=np.array([[0.0, 0.0], [np.nan, 1.0]]),
                      load_factors=np.array([0.0, 0.5]), volume_fraction=0.5)
    assert any("non-finite path" in p for p in soundness(nan_path, 0.1, 5.0))
    short = Result(Status.CONVERGED, "", path=np.zeros((2, 2)), load_factors=np.array([0.0, 0.5]),
                   volume_fraction=0.5)
    assert any("full load" in p for p in soundness(short, 0.1, 5.0))
    bug = Result(Status.INTERNAL_ERROR, "TypeError: boom")
    assert any("internal error" in p for p in soundness(bug, 0.1, 5.0))
    assert any("overran" in p for p in soundness(Result(Status.TIMEOUT, "t"), 60.0, 5.0))
    assert soundness(Result(Status.INFEASIBLE, "ports cut off"), 0.01, 5.0) == []


def test_a_few_hundred_random_designs_never_raise_hang_or_return_nan(small_scene, space):
    """300 draws of the four families on the small scene, 2 s deadline each."""
    records = run_sweep(small_scene, space, 300, 7, 2.0)
    unsound = [(r.kind, r.index, r.problems) for r in records if r.problems]
    assert not unsound
    histogram = status_histogram(records)
    assert sum(histogram["all"].values()) == 300
    assert set(histogram) == {"all", *KINDS}
    assert histogram["all"]["converged"] > 20  # the sweep reaches the FE and contact code...
    assert sum(r.touched for r in records) > 3  # ...including touched discs
    assert histogram["all"]["infeasible"] > 100  # and the rejections before any FE work
    summary = report(records, small_scene.name, 7, 2.0)
    assert summary["time"]["max_s"] < 2.0 * 1.5 + 2.0
    text = markdown(summary)
    assert "| `converged` |" in text and "Unsound results" in text


def test_stress_command(tmp_path, capsys):
    docs = tmp_path / "accuracy.md"
    docs.write_text("# Accuracy\n\nhand-written text\n")
    code = stress_main([config_path("scenes", "small.yaml"), "--count", "12", "--deadline", "2", "--json",
                        "--quiet", "--docs", str(docs), "--save", str(tmp_path / "cases"), "--slowest", "3"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["count"] == 12 and summary["problems"] == []
    assert len(summary["slowest"]) == 3
    text = docs.read_text()
    assert text.startswith("# Accuracy\n\nhand-written text\n") and "<!-- BEGIN generated:stress -->" in text
    saved = sorted(p.name for p in (tmp_path / "cases").iterdir())
    assert len(saved) == 3
    d = Design.from_yaml(tmp_path / "cases" / saved[0])
    assert d.masks.shape[1] == 5


@pytest.mark.parametrize("args", [["--count", "0"], ["--deadline", "nan"], ["--deadline", "-1"],
                                  ["--kinds", "mutation,bogus"], ["--kinds", ","]])
def test_stress_refuses_bad_options(args, capsys):
    assert stress_main([config_path("scenes", "small.yaml"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err
