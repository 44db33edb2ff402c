"""The store survives a crash at any file operation of an --overwrite and of a schema-1 migration,
rebuilds a damaged head from its journal, and refuses a damaged batch on resume."""

import copy
import os
import shutil

import pytest

from campaign.service import journal
from campaign.service.digest import digest
from campaign.service.store import HDF5Store, StoreError
from test_store import more_rows, sample_state, write_v1


class Crash(BaseException):
    """The process 'dies' here (a BaseException: no ``except Exception`` on the way catches it)."""


@pytest.fixture
def crash_at(monkeypatch):
    """``crash_at(k)``: the k-th call of os.replace/remove/fsync/open(2) raises :class:`Crash`
    instead of running (every state a ``kill -9`` can leave between two file operations)."""
    calls = {"n": 0, "at": 0}

    def wrap(fn):
        def counted(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == calls["at"]:
                raise Crash
            return fn(*args, **kwargs)
        return counted

    for name in ("replace", "remove", "fsync", "open"):
        monkeypatch.setattr(os, name, wrap(getattr(os, name)))

    def arm(k):
        calls["n"], calls["at"] = 0, k
    return arm


def second_campaign():
    """Another campaign than :func:`sample_state`'s (other physics, other rows)."""
    state = sample_state(7)
    state.meta.update(physics_sha256="def", name="t")
    state.chains[0].best["objective"] = 1.25
    return state


def files(directory):
    return sorted(os.listdir(directory))


def crash_everywhere(path, write, expected, crash_at):
    """Run ``write()`` with a crash at its 1st, 2nd, ... file operation, the store's files reset
    from ``path``'s siblings each time; after each crash a reader (before any cleanup) and a
    writer's cleanup must find one of ``expected`` (digests). Returns the digests seen."""
    directory = os.path.dirname(path)
    backup = directory + "-backup"
    shutil.copytree(directory, backup)
    seen = []
    for k in range(1, 200):
        shutil.rmtree(directory)
        shutil.copytree(backup, directory)
        crash_at(k)
        try:
            write()
        except Crash:
            crash_at(0)
        else:
            crash_at(0)
            assert digest(HDF5Store(path).read()) == expected[-1]
            return seen
        got = digest(HDF5Store(path).read())
        assert got in expected, f"crash at file operation {k}"
        cleaned = HDF5Store(path)
        cleaned.remove_stale_temporaries()
        assert digest(cleaned.read()) == got, k
        assert set(files(directory)) <= {"c.h5", "c.h5.journal"}, k  # no temporary left behind
        seen.append(got)
    raise AssertionError("the write never completed")


def test_a_crash_anywhere_in_an_overwrite_leaves_the_old_or_the_new_campaign(tmp_path, crash_at):
    """Before: the old head and journal were deleted first, so a crash before the new head left no store."""
    path = str(tmp_path / "s" / "c.h5")
    os.makedirs(os.path.dirname(path))
    s, old = HDF5Store(path), sample_state(3)
    s.write(old)
    more_rows(old)
    s.write(old)
    old_digest = digest(HDF5Store(path).read())
    reference = HDF5Store(str(tmp_path / "ref.h5"))
    reference.write(second_campaign())
    new_digest = digest(reference.read())
    assert old_digest != new_digest
    seen = crash_everywhere(path, lambda: HDF5Store(path).write(second_campaign()), (old_digest, new_digest),
                            crash_at)
    assert old_digest in seen and new_digest in seen and len(seen) >= 8


def test_a_crash_anywhere_in_a_schema_1_migration_leaves_a_readable_store(tmp_path, crash_at):
    """Before: the schema-1 head was deleted before the new head existed."""
    path = str(tmp_path / "s" / "c.h5")
    os.makedirs(os.path.dirname(path))
    old = sample_state()
    expected = digest(copy.deepcopy(old))
    write_v1(path, old)

    def migrate():
        s = HDF5Store(path)
        s.write(s.read(resume=True))

    seen = crash_everywhere(path, migrate, (expected,), crash_at)
    assert len(seen) >= 6
    import h5py

    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == 2


def three_checkpoints(path):
    """A store of three checkpoints (the last one 'complete'); returns the digest after each."""
    s = HDF5Store(path)
    state = sample_state(3)
    s.write(state)
    digests = [digest(HDF5Store(path).read())]
    for steps in ((2, 3), (4,)):
        more_rows(state, steps=steps)
        state.meta["status"] = "complete" if steps == (4,) else "running"
        s.write(state)
        digests.append(digest(HDF5Store(path).read()))
    return digests


@pytest.mark.parametrize("damage", ["garbled", "missing", "truncated"])
def test_a_damaged_head_is_rebuilt_from_the_journal(tmp_path, capsys, damage):
    from campaign.cli import repair as cli_repair

    path = str(tmp_path / "c.h5")
    digests = three_checkpoints(path)
    with open(path + ".journal", "ab") as fh:
        fh.write(b"CCMBATCH\x07\x00")  # and a torn frame of a checkpoint killed later
    if damage == "missing":
        os.remove(path)
    else:
        size = os.path.getsize(path)
        with open(path, "r+b") as fh:
            if damage == "garbled":
                fh.seek(size // 3)
                fh.write(b"\xff" * 4096)
            else:
                fh.truncate(size // 2)
        with pytest.raises(StoreError, match="ccm-campaign repair"):
            HDF5Store(path).read(resume=True)
    assert cli_repair.main([path]) == 0
    out = capsys.readouterr().out
    assert "rebuilt" in out and "'complete'" in out
    assert digest(HDF5Store(path).read()) == digests[-1]
    assert os.path.exists(path + ".damaged") == (damage != "missing")
    assert cli_repair.main([path]) == 0 and "nothing to repair" in capsys.readouterr().out


def frame_positions(path):
    """(start, payload length) of every frame of the journal of ``path``, read with the documented framing."""
    out, pos = [], journal.JOURNAL_HEADER
    with open(path + ".journal", "rb") as fh:
        data = fh.read()
    while pos + journal.FRAME.size <= len(data):
        _, n, _ = journal.FRAME.unpack_from(data, pos)
        out.append((pos, n))
        pos += journal.FRAME.size + n
    return out


def damage_frame(path, index):
    """Flip bytes in the middle of the payload of frame ``index`` of the journal of ``path``; returns its start."""
    pos, length = frame_positions(path)[index]
    with open(path + ".journal", "r+b") as fh:
        fh.seek(pos + journal.FRAME.size + length // 2)
        fh.write(b"\x00\xff\x00\xff")
    return pos


def test_resume_refuses_a_damaged_batch_naming_it(tmp_path):
    """Before: resume checked only the journal's header and size."""
    path = str(tmp_path / "c.h5")
    three_checkpoints(path)
    pos = damage_frame(path, 2)  # the second checkpoint's rows (frames: one per checkpoint)
    with pytest.raises(StoreError, match=f"batch 2 at byte {pos} is damaged"):
        HDF5Store(path).read(resume=True)


def test_repair_rolls_back_past_a_damaged_batch_only_when_asked(tmp_path, capsys):
    from campaign.cli import repair as cli_repair

    path = str(tmp_path / "c.h5")
    digests = three_checkpoints(path)
    pos = damage_frame(path, 2)
    assert cli_repair.main([path]) == 2
    err = capsys.readouterr().err
    assert f"batch 2 at byte {pos} is damaged" in err and "--rollback" in err and err.count("\n") == 1
    assert cli_repair.main([path, "--rollback"]) == 0
    assert digest(HDF5Store(path).read()) == digests[0]  # the first checkpoint, whose head copy precedes it
    # a writer continues from there and cuts the damaged bytes off
    s = HDF5Store(path)
    state = s.read(resume=True)
    more_rows(state, steps=(2,))
    s.write(state)
    assert HDF5Store(path).read().chains[0].history["step"] == [0, 1, 2]


def test_repair_of_a_missing_store_says_so(tmp_path, capsys):
    from campaign.cli import repair as cli_repair

    assert cli_repair.main([str(tmp_path / "none.h5")]) == 2
    assert "no such store" in capsys.readouterr().err


def test_a_first_checkpoint_that_failed_is_written_again_as_a_new_campaign(tmp_path, monkeypatch):
    """An --overwrite's first write fails (e.g. the disk is full) while it swaps the journals;
    the old campaign still reads, and the next write of the same store object starts the
    journal afresh instead of appending to a journal that is not in place."""
    path = str(tmp_path / "c.h5")
    HDF5Store(path).write(sample_state(3))
    old = digest(HDF5Store(path).read())
    s, state = HDF5Store(path), second_campaign()
    expected = copy.deepcopy(state)
    replace = os.replace

    def full(src, dst):
        if dst == path + ".journal":
            raise OSError(28, "No space left on device")
        return replace(src, dst)

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError):
        s.write(state)
    monkeypatch.undo()
    assert digest(HDF5Store(path).read()) == old
    s.write(state)
    assert digest(HDF5Store(path).read()) == digest(expected)
