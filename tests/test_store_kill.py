"""``kill -9`` of a campaign at seeded random file operations of a schema-1 migration, an
--overwrite, a checkpoint and a shutdown: after every kill the store reads, and resuming it
reaches the digest of the uninterrupted campaign.

The run to kill is a forked child of the test process (:func:`harness`) whose store modules
see a stand-in for ``os`` that counts the file operations they make (open, fsync, link,
replace, remove) and sends ``SIGKILL`` to the process just before the chosen one: every
state a kill can leave between two file operations of the store or its lock is reachable,
where killing at a random *time* mostly hits the start-up or the evaluations.
"""

import json
import os
import pathlib
import random
import shutil
import signal
import tempfile
import time

import pytest
import yaml

from campaign.cli import run as cli_run
from campaign.service import journal, run_lock, store, store_head
from campaign.service.digest import digest
from campaign.service.store import HDF5Store, StoreError
from test_campaign_cli import write_config
from test_store import write_v1

class CountingOs:
    """Stands in for ``os`` in the store modules of the run to kill: counts their file
    operations and sends SIGKILL to the process just before the ``kill_at``-th."""

    OPS = ("open", "fsync", "link", "replace", "remove")

    def __init__(self, counts, kill_at):
        self.counts, self.kill_at = counts, kill_at

    def __getattr__(self, name):
        real = getattr(os, name)
        if name not in self.OPS:
            return real

        def counted(*args, **kwargs):
            self.counts["ops"] += 1
            if self.counts["ops"] == self.kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return real(*args, **kwargs)
        return counted


def _child(kill_at, term_after, argv, counts):
    """In the forked child: the store modules count file operations, and after the
    ``term_after``-th checkpoint the run is sent SIGTERM (a stop request); then run."""
    for module in (journal, run_lock, store, store_head):
        module.os = CountingOs(counts, kill_at)
    write = store.HDF5Store.write

    def counted_write(self, state):
        write(self, state)
        self.last_write_s = 0.0  # checkpoint every interval (0.15 s), not every 20 writes' time: many in a short run
        counts["writes"] += 1
        counts["first_write_ops"] = counts["first_write_ops"] or counts["ops"]
        if counts["writes"] == term_after:  # a stop request; the kill is counted from here on
            counts["ops"] = 0
            os.kill(os.getpid(), signal.SIGTERM)

    store.HDF5Store.write = counted_write
    return cli_run.main(argv)


def harness(kill_at, term_after, *argv):
    """``ccm-campaign run argv`` in a forked child (no start-up: everything is imported),
    killed before its ``kill_at``-th store file operation (0: never; counted from the SIGTERM
    sent after the ``term_after``-th checkpoint, if any); returns (exit code, -9 if killed;
    the counts of an unkilled run)."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child never returns into pytest
        code = 1
        try:
            os.close(read)
            counts = {"ops": 0, "writes": 0, "first_write_ops": None}
            code = _child(kill_at, term_after, list(argv), counts)
            os.write(write, json.dumps(counts).encode())
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as fh:
        data = fh.read()
    _, status = os.waitpid(pid, 0)
    code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
    return code, json.loads(data) if data else None


class Campaigns:
    """Two small synthetic campaigns, A and B (another seed), in one store path, and the
    digests of their uninterrupted runs, from stores of their own.

    ``cfg_a`` (evaluations of 10 ms) is what is killed, so that checkpoints fall between
    evaluations; ``fast_a``/``fast_b`` (instant evaluations) build the stores to start from
    and finish the killed runs. How long an evaluation takes is not part of the physics:
    all give the same trajectories.
    """

    def __init__(self, directory):
        self.directory = directory
        self.cache = set()  # partial stores already run once
        self.cfg_a, self.out = write_config(directory, name="a", steps=40, cost=0.01, replicas=1,
                                            store={"checkpoint_interval_s": 0.15})
        data = yaml.safe_load(open(self.cfg_a))
        self.fast_a = self._variant("fast_a", data, synthetic={**data["synthetic"], "cost_s": 0.0})
        self.fast_b = self._variant("fast_b", data, seed=6, synthetic={**data["synthetic"], "cost_s": 0.0})
        self.digest_a = self._reference(self.fast_a)
        self.digest_b = self._reference(self.fast_b)
        assert self.digest_a != self.digest_b

    def _variant(self, name, data, **changes):
        path = str(self.directory / f"{name}.yaml")
        yaml.safe_dump({**data, **changes}, open(path, "w"))
        return path

    def _reference(self, cfg):
        path = str(self.directory / (os.path.basename(cfg) + "-ref.h5"))
        assert cli_run.main([cfg, "--serial", "--output", path]) == 0
        return digest(HDF5Store(path).read())

    def reset(self):
        for tail in ("", ".journal", ".lock"):
            if os.path.exists(self.out + tail):
                os.remove(self.out + tail)

    def partial(self, cfg, steps):
        """The store holds ``cfg`` run to ``steps`` steps (complete at that budget; run once, then copied)."""
        self.reset()
        key = str(self.directory / f"{os.path.basename(cfg)}-{steps}")
        if key not in self.cache:
            assert cli_run.main([cfg, "--serial", "--steps", str(steps)]) == 0
            for tail in ("", ".journal"):
                shutil.copyfile(self.out + tail, key + tail)
            self.cache.add(key)
        for tail in ("", ".journal"):
            shutil.copyfile(key + tail, self.out + tail)

    def as_schema_1(self):
        """Rewrite the store in the single-snapshot layout of schema 1."""
        state = HDF5Store(self.out).read()
        self.reset()
        write_v1(self.out, state)


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The campaigns in memory-backed /dev/shm where there is one: a kill -9 leaves the page
    cache intact, so what it tests does not depend on fsync, which costs ~30 ms on this disk
    (a checkpoint's three fsyncs would stretch the checkpoint interval to seconds)."""
    if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK):
        directory = tempfile.mkdtemp(prefix="ccm-kill-", dir="/dev/shm")
        yield Campaigns(pathlib.Path(directory))
        shutil.rmtree(directory)
    else:
        yield Campaigns(tmp_path_factory.mktemp("kill"))


def found_after_kill(out):
    """The store as a reader finds it right after the kill, before any writer cleaned up
    (None: it does not read)."""
    try:
        return HDF5Store(out).read()
    except StoreError:
        return None


def readable_digest(out):
    return digest(HDF5Store(out).read())


def finish(c):
    """Resume A to its end in this process; the digest of the result."""
    assert cli_run.main([c.fast_a, "--serial", "--resume"]) == 0
    return readable_digest(c.out)


def kill_in_migration(c, rng, ops):
    """A schema-1 store of A at 10 steps resumed to 40 steps, killed in its first checkpoint
    (the one that writes the store anew)."""
    c.partial(c.fast_a, 10)
    c.as_schema_1()
    code, _ = harness(rng.randint(1, ops["migration"]), 0, c.cfg_a, "--serial", "--resume")
    found = found_after_kill(c.out)
    return code, found, found and finish(c)


def kill_in_overwrite(c, rng, ops):
    """B complete in the store, A started over it with --overwrite and killed in or around its
    first checkpoint: the store is B as it was, or A."""
    c.partial(c.fast_b, 40)
    code, _ = harness(rng.randint(1, ops["overwrite"]), 0, c.cfg_a, "--serial", "--overwrite")
    found = found_after_kill(c.out)
    if found is None:
        return code, None, None
    if found.meta["campaign_seed"] != yaml.safe_load(open(c.cfg_a))["seed"]:  # B untouched: start over again
        assert digest(found) == c.digest_b
        assert cli_run.main([c.fast_a, "--serial", "--overwrite"]) == 0
        return code, found, readable_digest(c.out)
    return code, found, finish(c)


def kill_in_checkpoints(c, rng, ops):
    """A at 10 steps resumed to 40 and killed at any file operation of the run (its checkpoints,
    the lock's renewals and its release)."""
    c.partial(c.fast_a, 10)
    code, _ = harness(rng.randint(1, ops["run"]), 0, c.cfg_a, "--serial", "--resume")
    found = found_after_kill(c.out)
    return code, found, found and finish(c)


def kill_in_shutdown(c, rng, ops):
    """A at 10 steps resumed, stopped by SIGTERM after its 3rd checkpoint, killed at a file
    operation of the shutdown (the final checkpoint, the lock's release)."""
    c.partial(c.fast_a, 10)
    code, _ = harness(rng.randint(1, ops["shutdown"]), 3, c.cfg_a, "--serial", "--resume")
    found = found_after_kill(c.out)
    return code, found, found and finish(c)


#: Fewest file operations of each phase (a migration's or an overwrite's first checkpoint,
#: a resumed run of A from 10 to 40 steps, a shutdown after SIGTERM), below what
#: :func:`calibrate` counts here: kills drawn below them always land in the phase.
FLOORS = {"migration": 10, "overwrite": 10, "run": 40, "shutdown": 5}


def calibrate(c):
    """The file operations of each phase, counted in runs that are not killed."""
    c.partial(c.fast_a, 10)
    c.as_schema_1()
    code, counts = harness(0, 0, c.cfg_a, "--serial", "--resume")
    assert code == 0
    ops = {"migration": counts["first_write_ops"]}
    c.partial(c.fast_b, 40)
    code, counts = harness(0, 0, c.cfg_a, "--serial", "--overwrite")
    assert code == 0
    ops["overwrite"] = counts["first_write_ops"] + 6  # and a little past it (the first renewal)
    c.partial(c.fast_a, 10)
    code, counts = harness(0, 0, c.cfg_a, "--serial", "--resume")
    assert code == 0 and counts["writes"] > 3
    ops["run"] = counts["ops"]
    c.partial(c.fast_a, 10)
    code, counts = harness(0, 3, c.cfg_a, "--serial", "--resume")
    assert code == 3  # interrupted, checkpointed
    ops["shutdown"] = counts["ops"]  # counted from the SIGTERM on
    assert all(ops[k] >= FLOORS[k] for k in FLOORS), ops
    return ops


PHASES = (kill_in_migration, kill_in_overwrite, kill_in_checkpoints, kill_in_shutdown)


def kill_campaign(c, kills, seed, ops):
    """``kills`` kills spread over the four phases, each before a file operation drawn up to
    ``ops[phase]``; returns a summary of what was found."""
    rng = random.Random(seed)
    summary = {"kills": 0, "killed": 0, "unreadable": 0, "digest_matches": 0}
    t0 = time.monotonic()
    for i in range(kills):
        code, found, final = PHASES[i % len(PHASES)](c, rng, ops)
        summary["kills"] += 1
        summary["killed"] += code == -9
        summary["unreadable"] += found is None
        summary["digest_matches"] += final == c.digest_a
    summary["seconds"] = round(time.monotonic() - t0, 1)
    print(json.dumps(summary))
    assert summary["unreadable"] == 0 and summary["digest_matches"] == kills, summary
    return summary


def test_four_kills_one_per_phase_each_resume_reaching_the_uninterrupted_digest(campaigns):
    summary = kill_campaign(campaigns, 4, seed=1, ops=FLOORS)
    assert summary["killed"] == 4 and summary["digest_matches"] == 4


@pytest.mark.slow  # about 2 minutes on 2 cores
def test_fifty_kills_in_migration_overwrite_checkpoint_and_shutdown(campaigns):
    summary = kill_campaign(campaigns, 50, seed=50, ops=calibrate(campaigns))
    assert summary["killed"] >= 45 and summary["digest_matches"] == 50
