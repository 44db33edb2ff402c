"""The results store: a compact head beside an append-only journal, written by the master only.

A store ``STORE`` is two files:

* ``STORE``, the *head*: one HDF5 file with what is small and replaced as a
  whole at each checkpoint (metadata, input files, per chain its identity,
  chain state, best design, detail and last history row) and the committed
  length of the journal. Published atomically: written to ``STORE.tmp-<pid>``,
  flushed, fsynced and renamed over ``STORE`` (then the directory is fsynced).
* ``STORE.journal``: the rows that only grow (the evaluation log, the chains'
  history rows and accepted designs). Each checkpoint appends one *batch*,
  the rows since the previous checkpoint as an HDF5 file image (at some
  checkpoints with a compressed copy of the head it publishes), framed by a
  magic word, its length and its CRC-32; fsyncs it; and only then publishes
  the head that counts it.

So a checkpoint costs time proportional to what changed (the new rows and
the head, whose size does not grow with the history), and the master keeps
in memory only rows not yet written (and the chains' recent steps the
circuit breaker reads). And:

* after ``kill -9`` at any moment, the head is the last complete checkpoint,
  and the journal bytes past its committed length (a batch whose head was
  never published) are ignored by readers and cut off by the next writer;
  a new campaign (first run, ``--overwrite``, a schema-1 store resumed) is
  written beside the old store and swapped in once durable
  (:class:`HDF5Store`), so some complete store is always readable;
* a head that does not open is rebuilt from the last head copy in the
  journal (:mod:`~campaign.service.store_repair`, ``ccm-campaign repair``);
* a reader (``report``) reads the head, then the journal up to the head's
  committed length; the writer only ever appends past it (and renames a new
  head into place), so a reader never sees a half-written row and never
  takes a lock the writer needs;
* no ``h5clear``, SWMR or file locking is needed, which also suits NFS.

Why not SWMR or resizable datasets written in place: with h5py 3.16 /
HDF5 2.0.0 here, a SWMR reader could not open a 2-D resizable dataset of a
live or killed writer ("invalid dataset size, likely file corruption"), a
killed SWMR file cannot be reopened without ``h5clear`` (not shipped with
h5py), and without SWMR a ``kill -9`` while HDF5 updates its chunk index or
object headers in place can leave a file that does not open at all. The
journal's batches are immutable HDF5 images: HDF5's format and library
throughout, no in-place update. See ``docs/store.md``.

The modules by job: :mod:`~campaign.service.store_model` (the campaign in memory and
what a checkpoint appends), :mod:`~campaign.service.store_codec` (HDF5 encoding),
:mod:`~campaign.service.store_head` (the head), :mod:`~campaign.service.journal` (the
journal's frames), :mod:`~campaign.service.store_v1` (the reader of schema version 1) and
:mod:`~campaign.service.run_lock` (the run lock); this module puts them together and
re-exports their public names.

Two implementations share one interface (``exists``, ``read``, ``write``):
:class:`HDF5Store` and :class:`MemoryStore` (for tests). ``write(state)``
appends what ``state`` holds that is not yet stored and then drops those
rows from ``state``; ``read()`` returns the whole campaign, ``read(resume=True)``
only the head (what a resumed run needs; the journal's batches are checked, not
decoded).
"""

from __future__ import annotations

import copy
import json
import os
import time
import uuid
import zlib

from campaign.service import journal
from campaign.service.journal import JOURNAL_HEADER, JournalReplaced
from campaign.service.run_lock import LockLost, RunLock
from campaign.service.store_codec import decode_batch, encode_batch, plain_scalar
from campaign.service.store_head import (FORMAT, LEGACY_SCHEMA_VERSIONS, SCHEMA_VERSION, encode_head, publish_head,
                                         read_head, schema_version)
from campaign.service.store_model import (EVAL_COLUMNS, Batch, CampaignState, ChainRecord, EvalLog,
                                          StoreError, after_batch, assemble, collect_batch, commit_batch,
                                          fill_value, head_meta)
from campaign.service.store_v1 import read_state_v1

#: Names other modules import from here (the store's public interface).
__all__ = [
    "EVAL_COLUMNS", "FORMAT", "LEGACY_SCHEMA_VERSIONS", "SCHEMA_VERSION", "Batch", "CampaignState", "ChainRecord",
    "EvalLog", "HDF5Store", "LockLost", "MemoryStore", "RunLock", "StoreError", "code_sha256", "fill_value",
    "new_state", "package_versions", "plain_scalar", "update_for_resume", "version_changes",
]


# -- implementations --------------------------------------------------------
class MemoryStore:
    """Keeps deep copies of the head and of every batch; same behaviour as :class:`HDF5Store`."""

    def __init__(self):
        self._head = None
        self._batches = []
        self.writes = 0

    def exists(self):
        return self._head is not None

    def read(self, resume=False):
        if self._head is None:
            raise StoreError("memory store is empty")
        head = copy.deepcopy(self._head)
        return head if resume else assemble(head, copy.deepcopy(self._batches))

    def write(self, state):
        batch = collect_batch(state)
        head = CampaignState(copy.deepcopy(head_meta(state, batch)), copy.deepcopy(state.inputs), [],
                             EvalLog(stored=state.evaluations.stored + len(batch.rows)))
        for rec in state.chains:
            after = after_batch(rec, batch)
            head.chains.append(copy.deepcopy(ChainRecord(
                rec.chain_id, rec.scene, rec.target, rec.replica, rec.budget, best=rec.best, detail=rec.detail,
                verified=rec.verified, state=rec.state, done=rec.done, stop_reason=rec.stop_reason,
                history_offset=after["history_stored"], accepted_offset=after["accepted_stored"], **after)))
        if len(batch):
            self._batches.append(copy.deepcopy(batch))
        self._head = head
        commit_batch(state, batch)
        self.writes += 1


class HDF5Store:
    """``STORE`` (head, replaced atomically) and ``STORE.journal`` (appended); see the module docstring.

    A new campaign (a first run, ``--overwrite``, or a schema-1 store resumed) writes its
    journal to ``STORE.journal.new`` and its head to a temporary file; only when both are
    durable does the old journal move to ``STORE.journal.old`` (where readers of the old
    head find it), the new journal into place and the new head over the old one. So at
    every moment one complete store is readable, the old one or the new one.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.journal_path = self.path + ".journal"
        self.last_write_s = 0.0
        #: Called before every write; raises to stop a writer that lost the run lock (RunLock.check).
        self.fence = None
        self._journal = None  # (id, committed bytes, batches) of the head last read or written
        self._copy_bytes = None  # size of the last head copy this writer put in the journal
        self._since_copy = 0  # bytes of rows appended since

    def exists(self):
        return os.path.exists(self.path)

    def read(self, resume=False):
        """The whole campaign; with ``resume``, only the head (rows stay in the journal, whose
        batches are checked)."""
        for _ in range(5):
            head, jinfo = self.read_head_file()
            if jinfo is None:  # the single-snapshot layout of schema 1
                return head
            try:
                _, batches = journal.committed(self._journal_file(jinfo[0]), jinfo,
                                               decode=None if resume else decode_batch)
            except JournalReplaced:
                time.sleep(0.05)  # a new campaign replaces the store (--overwrite): read the new head
                continue
            self._journal = jinfo
            return head if resume else assemble(head, batches)
        raise StoreError(f"{self.journal_path}: does not belong to {self.path}; `ccm-campaign repair {self.path}` "
                         "rebuilds the head from the journal, or start over with --overwrite")

    def _journal_file(self, jid):
        """Where the journal with id ``jid`` is: ``STORE.journal``, or ``STORE.journal.old`` while a
        new campaign's first checkpoint replaces the store."""
        for path in (self.journal_path, self.journal_path + ".old"):
            if journal.journal_id(path) == jid:
                return path
        if os.path.exists(self.journal_path):
            raise JournalReplaced
        return self.journal_path

    def read_head_file(self):
        """``(head, (journal id, committed bytes, batches))`` of ``STORE`` as it is (the journal info is
        None for schema 1, whose head holds everything); StoreError if it does not open."""
        import h5py

        try:
            with h5py.File(self.path, "r", locking=False) as f:
                if schema_version(f) == 1:
                    return read_state_v1(f), None
                return read_head(f)
        except (OSError, KeyError, ValueError) as err:
            raise StoreError(f"{self.path}: not a readable campaign store ({err}); if it is a damaged head, "
                             f"`ccm-campaign repair {self.path}` rebuilds it from the journal") from None

    def write(self, state):
        """Append the rows ``state`` holds that are not yet stored, publish the head, drop those rows."""
        if self.fence is not None:
            self.fence()
        t0 = time.perf_counter()
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        batch = collect_batch(state)
        fresh = self._journal is None  # a new campaign: a new journal beside the old store, if any
        new = (uuid.uuid4().hex, JOURNAL_HEADER, 0) if fresh else self._journal
        jid, end, count = new
        if fresh:
            journal.create(self.journal_path + ".new", jid)
        image = encode_head(state, batch, jid)
        copy = zlib.compress(image, 1) if self._copy_due(state) else None
        if len(batch) or copy is not None:
            payload = encode_batch(batch, copy)
            self._since_copy = 0 if copy is not None else self._since_copy + len(payload)
            self._copy_bytes = len(copy) if copy is not None else self._copy_bytes
            target = self.journal_path + ".new" if fresh else self.journal_path
            new = (jid, journal.append(target, end, payload), count + 1)
        publish_head(self.path, image, new, self._swap_journals if fresh else None)
        if fresh:
            _remove(self.journal_path + ".old")
        self._journal = new
        commit_batch(state, batch)
        self.last_write_s = time.perf_counter() - t0

    def _copy_due(self, state):
        """Put a copy of this head into the journal's batch? At a run's first and last
        checkpoint, and whenever the rows appended since the last copy outweigh it (so copies
        take at most about half of the journal)."""
        return (self._copy_bytes is None or state.meta.get("status") != "running"
                or self._since_copy >= self._copy_bytes)

    def _swap_journals(self):
        """The new campaign's journal into place, the old one aside (readers of the old head look there)."""
        if os.path.exists(self.journal_path):
            os.replace(self.journal_path, self.journal_path + ".old")
        os.replace(self.journal_path + ".new", self.journal_path)

    def remove_stale_temporaries(self):
        """Clean up after a killed writer (call with the run lock held).

        Deletes ``STORE.tmp-*`` and ``STORE.journal.new``; a ``STORE.journal.old`` left by a
        new campaign killed in its first checkpoint goes back into place if the head still
        names it (the new head was never published), or is deleted if the head names the new
        journal. With a head that does not open, it stays for ``ccm-campaign repair``.
        """
        directory, base = os.path.split(os.path.abspath(self.path))
        for name in os.listdir(directory):
            if name.startswith(base + ".tmp-"):
                os.remove(os.path.join(directory, name))
        _remove(self.journal_path + ".new")
        old = self.journal_path + ".old"
        if not os.path.exists(old):
            return
        try:
            _, jinfo = self.read_head_file()
        except StoreError:
            return
        named = jinfo[0] if jinfo else None
        if named is not None and named == journal.journal_id(old):
            os.replace(old, self.journal_path)
        elif named is None or named == journal.journal_id(self.journal_path):
            os.remove(old)
        journal.fsync_dir(directory)


def _remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


# -- a new campaign -------------------------------------------------------------
def new_state(config):
    """An empty :class:`CampaignState` for ``config``: identity, inputs, one record per chain."""
    meta = {
        "schema_version": SCHEMA_VERSION,
        "name": config.name,
        "status": "new",
        "config_source": os.path.abspath(config.source),
        "config_text": config.text,
        "config_json": config.to_json(),
        "config_sha256": _sha256_text(config.to_json()),
        "physics_json": json.dumps(config.physics(), sort_keys=True),
        "physics_sha256": config.physics_sha256(),
        "campaign_seed": config.seed,
        "evaluator": config.evaluator,
        "n_chains": len(config.chain_specs()),
        "versions": package_versions(),
        "created": time.time(),
        "elapsed_s": 0.0,
        "reproducible": True,
        "runs": [],
    }
    chains = config.data["chains"]
    inputs = {
        "scenes": [(p, config.files[p]) for p in chains["scenes"]],
        "targets": [(p, config.files[p]) for p in chains["targets"]],
        "files": {p: t for p, t in config.files.items() if p not in chains["scenes"] + chains["targets"]},
    }
    records = [ChainRecord(s.chain_id, s.scene, s.target, s.replica, config.steps) for s in config.chain_specs()]
    return CampaignState(meta, inputs, records)


def update_for_resume(state, config):
    """Record the (operational) config of a resumed run in ``state``'s metadata."""
    state.meta.update(
        config_text=config.text, config_json=config.to_json(), config_sha256=_sha256_text(config.to_json()),
        config_source=os.path.abspath(config.source), versions=package_versions(),
    )


def version_changes(recorded, current):
    """``name: old -> new`` for every package whose version differs (empty if none; hashes
    shortened to 12 characters)."""
    def shown(value):
        text = str(value or "-")
        return text[:12] if len(text) == 64 else text

    return [f"{k}: {shown(recorded.get(k))} -> {shown(current.get(k))}"
            for k in sorted(set(recorded) | set(current)) if recorded.get(k) != current.get(k)]


def package_versions():
    """Versions of the packages that decide the numbers (for the store's metadata)."""
    import importlib.metadata
    import platform

    out = {"python": platform.python_version()}
    for name in ("ccm-campaign", "numpy", "scipy", "numba", "llvmlite", "h5py", "mpi4py", "mpich"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = ""
    import h5py

    out["hdf5"] = h5py.version.hdf5_version
    out["code_sha256"] = code_sha256()
    return out


def code_sha256():
    """Hash of the source of the ``solver`` and ``campaign`` packages (catches edits of an editable install)."""
    import hashlib
    import pathlib

    import campaign
    import solver

    h = hashlib.sha256()
    for package in (solver, campaign):
        root = pathlib.Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root.parent)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def _sha256_text(text):
    import hashlib

    return hashlib.sha256(text.encode("utf-8")).hexdigest()