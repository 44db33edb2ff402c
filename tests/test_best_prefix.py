"""Scoring the best load prefix (``objective.best_prefix``) in a real campaign.

A design traces a path under its load; the target is that path's first part up to a
converged level. With the best prefix scored, the campaign keeps the design at the
load where that part ends, stores that part as its path, and a re-analysis of the
stored design at its stored load traces it again (the equilibrium path does not depend
on how the load is stepped, to the stepping's tolerance).
"""

import numpy as np
import pytest
import yaml

from campaign.cli import run as cli_run
from campaign.search.path_error import curve_gap
from campaign.service.store import HDF5Store
from helpers import config_path

LOAD = 300.0
#: Levels of the start design's path that form the target.
TARGET_LEVELS = 7


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    from solver import Design, Scene, analyze

    from campaign.studies.random_designs import feasible_samples, scene_space

    directory = tmp_path_factory.mktemp("prefix")
    scene = Scene.from_yaml(config_path("scenes", "small.yaml"))
    # The first seeded draw whose analysis converges with a few levels more than the target's.
    ((sample, _),) = feasible_samples(scene, scene_space(scene), 1, 0, kinds=("mutation",), max_draws=50,
                                      accept=lambda r: r.ok and len(r.path) > TARGET_LEVELS + 2)
    start = Design(sample.design.masks, LOAD)
    result = analyze(scene, start)
    assert result.ok and len(result.path) > TARGET_LEVELS + 2
    target = result.path[:TARGET_LEVELS] - result.path[0]
    (directory / "target.yaml").write_text(yaml.safe_dump({"points": target.tolist(), "note": "a prefix"}))
    (directory / "initial.yaml").write_text(yaml.safe_dump({"masks": start.masks.tolist(), "load": LOAD}))
    data = {
        "version": 1, "name": "prefix", "seed": 3, "evaluator": "solver",
        "chains": {"scenes": [config_path("scenes", "small.yaml")], "targets": [str(directory / "target.yaml")],
                   "replicas": 1},
        "initial": {"file": "initial.yaml"}, "stopping": {"steps": 3},
        "objective": {"preset": "designer", "best_prefix": True},
        "evaluation": {"verify_subcell": 0}, "progress": {"mode": "quiet"},
        "output": str(directory / "prefix.h5"),
    }
    (directory / "campaign.yaml").write_text(yaml.safe_dump(data))
    assert cli_run.main([str(directory / "campaign.yaml"), "--serial"]) == 0
    return HDF5Store(data["output"]).read(), result, target, scene


def test_the_design_is_kept_at_the_load_where_its_best_prefix_ends(campaign):
    state, start_result, target, _ = campaign
    (rec,) = state.chains
    first = next(a for a in rec.accepted if a["step"] == 0)  # the start design, scored first
    assert first["load"] == pytest.approx(LOAD * start_result.load_factors[TARGET_LEVELS - 1], rel=1e-12)
    assert np.allclose(first["path"], start_result.path[:TARGET_LEVELS], atol=1e-12)
    assert first["objective"] < 1e-6 + 15.0 * max(0.0, start_result.volume_fraction - 0.30)  # only the volume term


def test_a_reanalysis_at_the_stored_load_traces_the_stored_path(campaign):
    from solver import Design, analyze

    state, _, target, scene = campaign
    (rec,) = state.chains
    best = rec.best
    again = analyze(scene, Design(np.asarray(best["masks"]), float(best["load"])))
    length = float(np.sum(np.hypot(*np.diff(target, axis=0).T)))
    assert again.ok and again.load_factors[-1] == pytest.approx(1.0)
    # The same equilibrium path, stepped differently: within 1 % of the target's length.
    assert curve_gap(again.path, best["path"]) <= 0.01 * length
    assert np.allclose(again.path[-1], best["path"][-1], atol=0.01 * length)
