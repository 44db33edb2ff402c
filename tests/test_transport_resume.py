"""A resume accepts every legal change of an operational setting, or refuses it with exit
code 2 and one line naming the field.

Each case runs a small campaign, then resumes it with a larger budget and one setting
changed. Settings that cannot shape the trajectory must give the store of a fresh run of
the final budget (the same digest); stopping rules and verification may shape it (that
is what they are for), so there the resume only has to complete; a physics field is
refused.
"""

import os

import pytest
import yaml

from campaign.cli import run as cli_run
from campaign.service.store import HDF5Store
from test_campaign_cli import digest_of, write_config

#: (section, key, value) of changes that cannot change the campaign's trajectory.
NEUTRAL = [
    ("parallel", "speculation", 3), ("parallel", "prefetch", 2), ("parallel", "master_evaluates", False),
    ("parallel", "heartbeat_timeout_s", 5.0), ("parallel", "min_useful_share", 0.5),
    ("store", "checkpoint_interval_s", 5.0), ("progress", "mode", "log"), ("progress", "log_interval_s", 1.0),
    ("evaluation", "deadline_s", 100.0), ("evaluation", "deadline_clock", "wall"),
    ("evaluation", "kill_after_s", 100.0), ("evaluation", "verify_deadline_s", 100.0),
    ("synthetic", "cost_s", 0.001), ("synthetic", "jitter", 0.1), ("synthetic", "work", "spin"),
    ("synthetic", "fault_sleep_s", 10.0),
    ("circuit_breaker", "window", 200), ("circuit_breaker", "enabled", False),
    ("circuit_breaker", "max_failure_fraction", 0.5), (None, "name", "renamed"),
]
#: Changes that may shape what follows: the resume must complete.
SHAPING = [("stopping", "stall", 3), ("stopping", "target", 1.0e9), ("evaluation", "verify_subcell", 0),
           ("evaluation", "verify_subcell", 1)]


def changed(data, section, key, value):
    data = yaml.safe_load(yaml.safe_dump(data))
    if section is None:
        data[key] = value
    else:
        data.setdefault(section, {})[key] = value
    return data


def write(path, data):
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh)
    return str(path)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """The campaign run straight to the final budget of 16 steps, and its digest."""
    tmp = tmp_path_factory.mktemp("fresh")
    cfg, out = write_config(tmp, steps=16, cost=0.0, replicas=1)
    assert cli_run.main([cfg, "--serial"]) == 0
    return out


def resumed(tmp_path, section, key, value, capsys):
    """Run 8 steps, resume to 16 with the change; the exit code, stderr and the store."""
    cfg, out = write_config(tmp_path, steps=8, cost=0.0, replicas=1)
    assert cli_run.main([cfg, "--serial"]) == 0
    data = yaml.safe_load(open(cfg))
    data["stopping"]["steps"] = 16
    write(cfg, changed(data, section, key, value))
    capsys.readouterr()
    code = cli_run.main([cfg, "--serial", "--resume"])
    return code, capsys.readouterr().err, out


@pytest.mark.parametrize("section, key, value", NEUTRAL, ids=lambda v: str(v))
def test_a_resume_with_a_neutral_operational_change_gives_the_fresh_campaign(tmp_path, capsys, fresh, section, key,
                                                                            value):
    code, err, out = resumed(tmp_path, section, key, value, capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert digest_of(out, capsys) == digest_of(fresh, capsys)


@pytest.mark.parametrize("section, key, value", SHAPING, ids=lambda v: str(v))
def test_a_resume_with_a_changed_stopping_rule_or_verification_completes(tmp_path, capsys, section, key, value):
    code, err, out = resumed(tmp_path, section, key, value, capsys)
    assert code == 0, err
    state = HDF5Store(out).read()
    assert state.status == "complete" and all(8 <= c.steps <= 16 for c in state.chains)


@pytest.mark.parametrize("section, key, value, field", [
    (None, "seed", 6, "seed"), ("synthetic", "fault_fraction", 0.5, "synthetic.fault_fraction"),
    ("evaluation", "rest_overlap", "void", "evaluation.rest_overlap"),
    ("parallel", "prefetch", 0, "parallel.prefetch"), ("evaluation", "deadline_clock", "sundial",
                                                       "evaluation.deadline_clock"),
], ids=lambda v: str(v))
def test_a_resume_refuses_a_physics_change_or_a_bad_value_in_one_line_naming_the_field(tmp_path, capsys, section,
                                                                                     key, value, field):
    code, err, out = resumed(tmp_path, section, key, value, capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and field in lines[0], err
    assert not os.path.exists(out + ".lock")
    assert HDF5Store(out).read().status == "complete"
