"""Rebuild a store's head from the copies its journal keeps (``ccm-campaign repair STORE``).

Every checkpoint whose batch holds a copy of its head (a run's first and last checkpoint,
and whenever the rows since the last copy outweigh it) leaves a point the store can be
rebuilt to: the copy, with the journal's committed length set to the end of that batch. Rows appended after it are then past the committed length, as after a crash, and the
next run cuts them off and evaluates those steps again (identically: the digest of the
finished campaign does not change).
"""

from __future__ import annotations

import os
import shutil
import zlib

from campaign.service import journal
from campaign.service.store import HDF5Store
from campaign.service.store_codec import batch_head_copy
from campaign.service.store_head import publish_head
from campaign.service.store_model import StoreError


def repair(path, rollback=False):
    """Check the store at ``path`` and rebuild its head from the journal if it needs it.

    Parameters
    ----------
    path : str
        The head ``STORE`` (the journal is ``STORE.journal``).
    rollback : bool
        Allowed to go back past a damaged batch that the head's checkpoint needs, to the
        last copy of the head before it (later checkpoints are lost, not the campaign).

    Returns
    -------
    list of str
        What was found and done, one line each.

    Raises
    ------
    StoreError
        When there is nothing to rebuild from, or only ``rollback`` could rebuild it.
    """
    store = HDF5Store(path)
    store.remove_stale_temporaries()
    jid = journal.journal_id(store.journal_path)
    if jid is None:
        raise StoreError(f"{store.journal_path}: missing or not a journal; there is nothing to rebuild the "
                         "store from")
    try:
        _, jinfo = store.read_head_file()
        problem = None if jinfo is None or jinfo[0] == jid else (
            f"{path}: names journal {jinfo[0]}, but {store.journal_path} is journal {jid}")
    except StoreError as err:
        jinfo, problem = None, str(err)
    if problem is None and jinfo is None:
        return [f"{path}: a schema-1 store (no journal needed); nothing to repair"]
    frames, damage = _walk(store.journal_path)
    if problem is None:
        if damage is None or damage.pos >= jinfo[1]:
            store.read(resume=True)  # the committed batches, checked once more
            return [f"{path}: head and journal agree; nothing to repair"]
        problem = damage.describe(store.journal_path) + ", inside the head's committed length"
        if not rollback:
            raise StoreError(problem + "; `ccm-campaign repair STORE --rollback` goes back to the last "
                             "checkpoint before it (later checkpoints are evaluated again)")
    return [problem] + _rebuild(store, jid, frames, damage)


def _walk(journal_path):
    """Trusted frames of the whole journal file and the first damage (None: clean to its end)."""
    with open(journal_path, "rb") as fh:
        frames, _, damage = journal.walk(fh, os.fstat(fh.fileno()).st_size)
    return frames, damage


def _last_copy(journal_path, frames):
    """``(index, frame, head image)`` of the last of ``frames`` whose batch holds a head copy."""
    with open(journal_path, "rb") as fh:
        for index in range(len(frames) - 1, -1, -1):
            fh.seek(frames[index].pos + journal.FRAME.size)
            copy = batch_head_copy(fh.read(frames[index].length))
            if copy is not None:
                return index, frames[index], zlib.decompress(copy)
    raise StoreError(f"{journal_path}: holds no copy of a head (written by an older version?); the head cannot "
                     "be rebuilt")


def _rebuild(store, jid, frames, damage):
    """Publish the last head copy among ``frames`` (the trusted ones, before ``damage``) as the head;
    returns what was done."""
    index, copy, image = _last_copy(store.journal_path, frames)
    batches = index + 1
    lines = []
    if os.path.exists(store.path):
        shutil.copyfile(store.path, store.path + ".damaged")
        lines.append(f"kept the old head as {store.path}.damaged")
    publish_head(store.path, image, (jid, copy.end, batches))
    state = HDF5Store(store.path).read()  # the rebuilt store reads whole, every batch checked
    later = len(frames) - batches
    lines.append(f"rebuilt {store.path} from the copy of its head at byte {copy.pos} of the journal: status "
                 f"{state.status!r}, {sum(c.steps for c in state.chains)} chain steps, {len(state.evaluations)} "
                 f"evaluations; {later} later batch(es) dropped (the next run evaluates those steps again)")
    return lines
