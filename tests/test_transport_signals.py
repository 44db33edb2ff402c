"""Shutdown that is safe against any number of SIGINTs at any moment: at the start (while
the store is prepared and the workers start), mid-run, and while the workers are being
stopped after the last checkpoint; sent to the master alone or, like a terminal's Ctrl-C,
to its whole process group. Each time: exit code 3, no traceback, the lock released, a
store that reads and resumes to the uninterrupted campaign's digest.
"""

import os
import signal
import subprocess
import time

import pytest
import yaml

from campaign.cli import run as cli_run
from campaign.service.store import HDF5Store
from helpers import CAMPAIGN, wait_for
from test_campaign_cli import TIMEOUT, digest_of, reference_store, write_config


def status_of(store):
    try:
        return HDF5Store(store).read(resume=True).status
    except Exception:  # noqa: BLE001 - not written yet
        return ""


def fast_copy(cfg):
    """The same campaign and store with instant evaluations (the cost is not physics)."""
    data = yaml.safe_load(open(cfg))
    data["synthetic"]["cost_s"] = 0.0
    path = cfg[: -len(".yaml")] + "-fast.yaml"
    yaml.safe_dump(data, open(path, "w"))
    return path


def at_start(proc, out, send):
    """Signals while the run starts: as soon as the run lock exists, then 0.1 s later."""
    assert wait_for(lambda: os.path.exists(out + ".lock"), timeout=60)
    send()
    time.sleep(0.1)
    send()


def mid_run(proc, out, send):
    """Two signals 5 ms apart once steps are checkpointed, a third 0.3 s later."""
    assert wait_for(lambda: status_of(out) == "running", timeout=60)
    send()
    time.sleep(0.005)
    send()
    time.sleep(0.3)
    send()


def while_closing(proc, out, send):
    """One signal mid-run; three more once the final checkpoint is written, while the
    workers still finish the evaluations they hold (0.6 s each)."""
    assert wait_for(lambda: status_of(out) == "running", timeout=60)
    send()
    assert wait_for(lambda: status_of(out) == "interrupted", timeout=60)
    assert proc.poll() is None, "the workers should still be stopping"
    for _ in range(3):
        send()
        time.sleep(0.05)


@pytest.mark.parametrize("group", [False, True], ids=["master", "process-group"])
@pytest.mark.parametrize("moment", [at_start, mid_run, while_closing], ids=lambda f: f.__name__)
def test_any_number_of_sigints_at_any_moment_exit_3_with_a_consistent_store(tmp_path, capsys, moment, group):
    cfg, out = write_config(tmp_path, steps=30, cost=0.6, replicas=1)
    reference = reference_store(cfg)
    proc = subprocess.Popen([*CAMPAIGN, cfg, "--processes", "2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)

    def send():
        if proc.poll() is None:
            (os.killpg if group else os.kill)(proc.pid, signal.SIGINT)

    try:
        moment(proc, out, send)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == cli_run.EXIT_INTERRUPTED == 3, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert not os.path.exists(out + ".lock")
    assert HDF5Store(out).read().status == "interrupted"
    assert cli_run.main([fast_copy(cfg), "--resume"]) == 0
    assert digest_of(out, capsys) == digest_of(reference, capsys)
