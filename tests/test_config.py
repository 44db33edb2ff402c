"""Campaign YAML: defaults, strict validation (one message naming field and file), campaign identity."""

import os
import re

import pytest
import yaml

from campaign.cli import validate as cli_validate
from campaign.service.config import DELEGATED, SECTIONS, chain_settings, load_config, physics_differences
from helpers import ROOT, config_path
from solver.inputs.errors import InputError

SMALL = config_path("test-small.yaml")


def write(tmp_path, text, name="c.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def base_text():
    return f"""
version: 1
seed: 3
evaluator: synthetic
chains:
  scenes: [{config_path("scenes", "small.yaml")}]
  targets: [{config_path("targets", "kink1_mid_45.yaml")}]
stopping: {{steps: 10}}
"""


def test_small_config_resolves_with_defaults():
    config = load_config(SMALL)
    assert config.name == "test-small" and config.evaluator == "synthetic"
    assert config.data["chains"]["scenes"] == [config_path("scenes", "small.yaml")]  # relative to the config file
    assert config.output == "results/test-small.h5"  # relative to the working directory
    assert [(s.chain_id, s.target, s.replica) for s in config.chain_specs()] == [
        (0, 0, 0), (1, 0, 1), (2, 1, 0), (3, 1, 1)]
    assert config.data["parallel"] == {"speculation": "auto", "master_evaluates": "auto", "prefetch": "auto",
                                       "heartbeat_timeout_s": 30.0, "min_useful_share": 0.8,
                                       "backend": "builtin", "dask_scheduler": None}
    assert config.data["circuit_breaker"]["enabled"] is True
    settings = chain_settings(config)
    assert settings.spaces[0].grid == (4, 3)  # the scene file's design_space section
    assert settings.stopping.step_limit == 40 and settings.restart is None


def test_steps_override_and_operational_fields_keep_the_identity(tmp_path):
    config = load_config(SMALL)
    fewer = config.with_steps(3)
    assert fewer.steps == 3 and config.steps == 40
    assert fewer.physics_sha256() == config.physics_sha256()
    text = open(SMALL).read().replace("cost_s: 0.002", "cost_s: 0.5").replace("checkpoint_interval_s: 2.0",
                                                                            "checkpoint_interval_s: 9.0")
    other = load_config(write(tmp_path, text.replace("scenes/", f"{ROOT}/configs/scenes/")
                              .replace("targets/", f"{ROOT}/configs/targets/")))
    assert other.physics_sha256() == config.physics_sha256()
    with pytest.raises(InputError, match="--steps"):
        config.with_steps(0)


def test_physics_changes_are_named(tmp_path):
    a = load_config(write(tmp_path, base_text()))
    b = load_config(write(tmp_path, base_text().replace("seed: 3", "seed: 4") + "mutation: {probability: 0.2}\n",
                          "d.yaml"))
    assert physics_differences(a.physics(), b.physics()) == ["mutation.probability", "seed"]
    scene = tmp_path / "scene.yaml"
    scene.write_text(open(config_path("scenes", "small.yaml")).read() + "\n# edited\n")
    c = load_config(write(tmp_path, base_text().replace(config_path("scenes", "small.yaml"), str(scene)), "e.yaml"))
    assert physics_differences(a.physics(), c.physics()) == ["chains.scenes"]  # by content, not by path


BAD = [
    ("colour: red\n", "colour", "unknown key"),
    ("parallel: {prefech: 2}\n", "parallel.prefech", "unknown key"),
    ("seed: x\n", "seed", "must be an integer"),
    ("synthetic: {cost_s: 1e-3}\n", "synthetic.cost_s", "must be a number"),  # PyYAML reads 1e-3 as text
    ("synthetic: {fault: explode}\n", "synthetic.fault", "must be one of"),
    ("circuit_breaker: {max_failure_fraction: 0}\n", "circuit_breaker.max_failure_fraction", "must be >"),
    ("chains: {scenes: [nowhere.yaml], targets: [t.yaml]}\n", "chains.scenes[0]", "file not found"),
    ("evaluation: {deadline_s: -1}\n", "evaluation.deadline_s", "must be >"),
    ("mutation: {probability: 2}\n", "mutation.probability", "must be in"),
    ("stopping: {steps: 0}\n", "stopping.steps", "positive integer"),
    ("objective: {harmonics: 0}\n", "objective.harmonics", "must be in"),
    ("design_space: {grid: [0, 3]}\n", "design_space.grid", "must be [nx, ny]"),
    ("restart: {after: 5, jump: 1}\n", "restart.jump", "unknown key"),
    ("version: 2\n", "version", "must be 1"),
]


@pytest.mark.parametrize("patch, field, problem", BAD, ids=[b[1] for b in BAD])
def test_bad_config_names_field_and_file(tmp_path, capsys, patch, field, problem):
    data = yaml.safe_load(base_text())
    data.update(yaml.safe_load(patch))
    path = write(tmp_path, yaml.safe_dump(data))
    with pytest.raises(InputError) as info:
        load_config(path)
    assert info.value.field == field and problem in info.value.problem
    assert info.value.source == path
    assert cli_validate.main([path]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and path in err and "Traceback" not in err


def test_missing_target_file_and_broken_scene_are_reported_with_their_file(tmp_path):
    text = base_text().replace(config_path("targets", "kink1_mid_45.yaml"), "missing/target.yaml")
    with pytest.raises(InputError, match=r"chains\.targets\[0\]: file not found: .*missing/target\.yaml"):
        load_config(write(tmp_path, text))
    scene = tmp_path / "bad_scene.yaml"
    scene.write_text(open(config_path("scenes", "small.yaml")).read().replace("E: 2100.0", "E: -5"))
    path = write(tmp_path, base_text().replace(config_path("scenes", "small.yaml"), str(scene)), "s.yaml")
    with pytest.raises(InputError) as info:
        chain_settings(load_config(path))
    assert info.value.source == str(scene) and info.value.field.startswith("material.E")
    assert cli_validate.main([path]) == 2


def test_required_sections(tmp_path):
    with pytest.raises(InputError, match="stopping: missing"):
        load_config(write(tmp_path, base_text().replace("stopping: {steps: 10}", "")))
    with pytest.raises(InputError, match="chains.targets: missing"):
        load_config(write(tmp_path, "version: 1\nchains: {scenes: [%s]}\nstopping: {steps: 1}\n"
                          % config_path("scenes", "small.yaml")))


def test_validate_accepts_the_shipped_configs(capsys):
    for name in ("test-small.yaml", "sweep.yaml", "paper2016-example1.yaml", "paper2016-example2.yaml"):
        assert cli_validate.main([config_path(name)]) == 0, capsys.readouterr().err
        assert f"{config_path(name)}: valid." in capsys.readouterr().out


def test_every_key_is_documented():
    doc = open(os.path.join(ROOT, "docs", "campaign.md")).read()
    for section, keys in SECTIONS.items():
        for key in keys:
            name = f"{section}.{key}" if section else key
            assert re.search(rf"`{re.escape(name)}`", doc), f"docs/campaign.md does not document `{name}`"
    for section in DELEGATED:
        assert f"`{section}`" in doc
