"""The results store: a compact head beside an append-only journal, written by the master only.

A store ``STORE`` is two files:

* ``STORE``, the *head*: one HDF5 file with what is small and replaced as a
  whole at each checkpoint (metadata, input files, per chain its identity,
  chain state, best design, detail and last history row) and the committed
  length of the journal. Published atomically: written to ``STORE.tmp-<pid>``,
  flushed, fsynced and renamed over ``STORE`` (then the directory is fsynced).
* ``STORE.journal``: the rows that only grow (the evaluation log, the chains'
  history rows and accepted designs). Each checkpoint appends one *batch*,
  the rows since the previous checkpoint as an HDF5 file image, framed by a
  magic word, its length and its CRC-32; fsyncs it; and only then publishes
  the head that counts it.

So a checkpoint costs time proportional to what changed (the new rows and
the head, whose size does not grow with the history), and the master keeps
in memory only rows not yet written (and the chains' recent steps the
circuit breaker reads). And:

* after ``kill -9`` at any moment, the head is the last complete checkpoint,
  and the journal bytes past its committed length (a batch whose head was
  never published) are ignored by readers and cut off by the next writer;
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

Two implementations share one interface (``exists``, ``read``, ``write``):
:class:`HDF5Store` and :class:`MemoryStore` (for tests). ``write(state)``
appends what ``state`` holds that is not yet stored and then drops those
rows from ``state``; ``read()`` returns the whole campaign, ``read(resume=True)``
only the head (what a resumed run needs).
"""

from __future__ import annotations

import bisect
import copy
import io
import json
import math
import os
import socket
import struct
import time
import uuid
import zlib
from dataclasses import dataclass, field

import numpy as np

#: Version of the layout below; bump on any incompatible change.
SCHEMA_VERSION = 2
#: Older layouts this build still reads (1: the whole campaign in one snapshot).
LEGACY_SCHEMA_VERSIONS = (1,)
#: Value of the root attribute ``format``.
FORMAT = "ccm-campaign-store"
#: Start of ``STORE.journal``, followed by the 32-character journal id the head names.
JOURNAL_MAGIC = b"CCMJRNL1"
#: Start of each batch frame: magic, payload length (bytes), CRC-32 of the payload.
BATCH_MAGIC = b"CCMBATCH"
_FRAME = struct.Struct("<8sQI")
_JOURNAL_HEADER = len(JOURNAL_MAGIC) + 32

#: Columns of the per-evaluation log: name -> numpy dtype ("str" = text).
EVAL_COLUMNS = {
    "eval_id": "i8",       # master-side serial number (not deterministic)
    "chain": "i4",
    "step": "i8",
    "status": "str",
    "objective": "f8",     # NaN when not scored
    "used": "?",           # consumed by the chain (False: stale speculation or detail)
    "detail": "?",         # a re-evaluation of a best design for its mesh and contact
    "worker": "i4",
    "t_submit": "f8",      # wall clock (s since the epoch)
    "t_start": "f8",
    "t_end": "f8",
    "message": "str",      # short failure message
}


class EvalLog:
    """Column-oriented per-evaluation log; in memory only the rows not yet stored.

    Parameters
    ----------
    columns : dict of sequence, optional
        Rows already in the store, kept in memory (a full read).
    stored : int
        Further rows in the store that are not in memory (a writer's log).

    Attributes
    ----------
    columns : dict of list
        The rows in memory.
    held : set of int
        Row numbers (from :meth:`append`) not to write yet: outcomes that
        arrived but are not consumed, whose ``used`` flag may still change.
    """

    def __init__(self, columns=None, stored=0):
        self.columns = {name: list(columns[name]) if columns else [] for name in EVAL_COLUMNS}
        self.in_store = len(self.columns["eval_id"])  # leading rows of columns already stored
        self.stored = int(stored) + self.in_store  # rows in the store
        self.numbers = list(range(self.in_store))  # row number of each row in memory, ascending
        self.held = set()

    def __len__(self):
        """Rows of the campaign: stored ones and those in memory not yet stored."""
        return self.stored + len(self.numbers) - self.in_store

    def append(self, **row):
        """Add one row; returns its row number (for :meth:`mark_used`)."""
        for name in EVAL_COLUMNS:
            self.columns[name].append(row[name])
        number = self.numbers[-1] + 1 if self.numbers else self.stored
        self.numbers.append(number)
        return number

    def mark_used(self, number):
        """Set ``used`` of a row still in memory (held rows are)."""
        i = bisect.bisect_left(self.numbers, number)
        if i == len(self.numbers) or self.numbers[i] != number:
            raise KeyError(f"evaluation row {number} is no longer in memory")
        self.columns["used"][i] = True

    def arrays(self):
        """Columns in memory as numpy arrays (text columns as object arrays of str)."""
        return {name: _column_array(values, EVAL_COLUMNS[name]) for name, values in self.columns.items()}

    def unstored(self):
        """Indices (into the columns) of the rows to write now: not stored and not held."""
        return [i for i in range(self.in_store, len(self.numbers)) if self.numbers[i] not in self.held]

    def _dropped(self, written):
        """Forget the stored rows: those already in the store and ``written``."""
        gone = set(written) | set(range(self.in_store))
        keep = [i for i in range(len(self.numbers)) if i not in gone]
        self.columns = {name: [values[i] for i in keep] for name, values in self.columns.items()}
        self.numbers = [self.numbers[i] for i in keep]
        self.stored += len(written)
        self.in_store = 0


@dataclass
class ChainRecord:
    """Everything the store keeps about one chain.

    Attributes
    ----------
    chain_id, scene, target, replica : int
    budget : int
        Step budget the chain runs to.
    history : dict of list
        Columns with one entry per consumed step, from step ``history_offset``
        on (all steps after a full read): ``step``, ``status``, ``objective``,
        ``accepted``, ``current_objective``, ``best_objective``, ``epoch``,
        ``wall_time``, ``terms.<term>``, ``current.<term>``, ``best.<term>``
        and cumulative ``n_<status>`` counts. Always rectangular: a cell a
        step did not have is NaN (counts: 0).
    accepted : list of dict
        Accepted designs, from the ``accepted_offset``-th on: ``step``,
        ``objective``, ``masks``, ``load``, ``path``.
    best : dict or None
        ``step``, ``objective``, ``terms``, ``masks``, ``load``, ``path``.
    detail : dict or None
        Mesh, displacements and contact history of the best design (arrays).
    verified : dict or None
        The best design analysed at the verification fidelity (``evaluation.verify_subcell``):
        ``step``, ``subcell``, ``status``, ``message``, ``objective``, ``terms``, ``path``,
        ``load_factors``, ``onset``, ``volume_fraction``, ``newton_iterations``.
    state : dict or None
        ``chain.state_dict()`` at the checkpoint, for resume. After a full
        read its ``history`` holds every step; the head keeps only the
        chain's recent steps (``history_start`` says from which step).
    done : bool
    stop_reason : str
    history_offset, history_stored : int
        Step of the first history row in memory; history rows in the store.
    history_last : dict or None
        The last stored history row, every column seen so far (to continue
        the cumulative columns when the stored rows are not in memory).
    accepted_offset, accepted_stored : int
        The same for accepted designs.
    accepted_last_step : int
        Step of the last stored accepted design (-1: none).
    """

    chain_id: int
    scene: int
    target: int
    replica: int
    budget: int
    history: dict = field(default_factory=dict)
    accepted: list = field(default_factory=list)
    best: dict | None = None
    detail: dict | None = None
    verified: dict | None = None
    state: dict | None = None
    done: bool = False
    stop_reason: str = ""
    history_offset: int = 0
    history_stored: int = 0
    history_last: dict | None = None
    accepted_offset: int = 0
    accepted_stored: int = 0
    accepted_last_step: int = -1

    @property
    def steps(self):
        """Consumed steps recorded in the history (stored or in memory)."""
        return self.history_offset + len(self.history.get("step", ()))

    @property
    def last_accepted_step(self):
        """Step of the last accepted design recorded (-1: none)."""
        return int(self.accepted[-1]["step"]) if self.accepted else self.accepted_last_step

    def last_history_row(self):
        """The last history row recorded (every column seen so far), or {}."""
        if self.history.get("step"):
            return {k: v[-1] for k, v in self.history.items()}
        return dict(self.history_last or {})


def fill_value(column):
    """Value of a history cell a step did not have."""
    return 0 if column.startswith("n_") else math.nan


@dataclass
class CampaignState:
    """The whole campaign as the master holds it.

    Attributes
    ----------
    meta : dict
        Plain JSON data: config text and hashes, versions, run log, status.
    inputs : dict
        ``{"scenes": [(path, text)], "targets": [(path, text)], "files": {path: text}}``.
    chains : list of ChainRecord
    evaluations : EvalLog
    """

    meta: dict
    inputs: dict
    chains: list
    evaluations: EvalLog = field(default_factory=EvalLog)

    @property
    def status(self):
        return self.meta.get("status", "")


class StoreError(RuntimeError):
    """The store cannot be used as asked (locked, wrong schema, unreadable)."""


# -- batches: what one checkpoint appends -----------------------------------------
@dataclass
class Batch:
    """The rows one checkpoint appends.

    Attributes
    ----------
    evaluations : dict of ndarray
        Evaluation rows, :data:`EVAL_COLUMNS`.
    rows : list of int
        Their indices in the writer's :class:`EvalLog` columns.
    history : dict
        ``chain_id -> {column: list}``: new history rows.
    accepted : dict
        ``chain_id -> list of dict``: new accepted designs.
    """

    evaluations: dict
    rows: list
    history: dict
    accepted: dict

    def __len__(self):
        return (len(self.rows) + sum(len(h.get("step", ())) for h in self.history.values())
                + sum(len(a) for a in self.accepted.values()))


def collect_batch(state):
    """The rows of ``state`` not yet stored (nothing is changed)."""
    log = state.evaluations
    rows = log.unstored()
    evaluations = {name: _column_array([log.columns[name][i] for i in rows], kind)
                   for name, kind in EVAL_COLUMNS.items()}
    history, accepted = {}, {}
    for rec in state.chains:
        start = rec.history_stored - rec.history_offset
        if len(rec.history.get("step", ())) > start:
            history[rec.chain_id] = {k: v[start:] for k, v in rec.history.items()}
        start = rec.accepted_stored - rec.accepted_offset
        if len(rec.accepted) > start:
            accepted[rec.chain_id] = rec.accepted[start:]
    return Batch(evaluations, rows, history, accepted)


def _after(rec, batch):
    """Counters of ``rec`` in the store once ``batch`` is in it."""
    new = batch.history.get(rec.chain_id, {})
    last = dict(rec.history_last or {})
    if rec.history:  # in memory: every column the record has seen
        last.update({k: fill_value(k) for k in rec.history})
    if new.get("step"):
        last.update({k: v[-1] for k, v in new.items()})
    elif rec.history.get("step"):
        last.update(rec.last_history_row())
    acc = batch.accepted.get(rec.chain_id, [])
    return {
        "history_stored": rec.steps,
        "history_last": last or None,
        "accepted_stored": rec.accepted_offset + len(rec.accepted),
        "accepted_last_step": int(acc[-1]["step"]) if acc else rec.last_accepted_step,
    }


def commit_batch(state, batch):
    """Drop from ``state`` the rows now stored (rows and designs are kept only in the store)."""
    for rec in state.chains:
        after = _after(rec, batch)
        rec.history = {}
        rec.accepted = []
        rec.history_offset = after["history_stored"]
        rec.accepted_offset = after["accepted_stored"]
        for key, value in after.items():
            setattr(rec, key, value)
    state.evaluations._dropped(batch.rows)


def _head_meta(state, batch):
    return {**state.meta, "n_evaluations": state.evaluations.stored + len(batch.rows)}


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
        return head if resume else _assemble(head, copy.deepcopy(self._batches))

    def write(self, state):
        batch = collect_batch(state)
        head = CampaignState(copy.deepcopy(_head_meta(state, batch)), copy.deepcopy(state.inputs), [],
                             EvalLog(stored=state.evaluations.stored + len(batch.rows)))
        for rec in state.chains:
            after = _after(rec, batch)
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
    """``STORE`` (head, replaced atomically) and ``STORE.journal`` (appended); see the module docstring."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self.journal_path = self.path + ".journal"
        self.last_write_s = 0.0
        #: Called before every write; raises to stop a writer that lost the run lock (RunLock.check).
        self.fence = None
        self._journal = None  # (id, committed bytes, batches) of the head last read or written

    def exists(self):
        return os.path.exists(self.path)

    def read(self, resume=False):
        """The whole campaign; with ``resume``, only the head (rows stay in the journal)."""
        for _ in range(5):
            head, journal = self._read_head()
            if journal is None:  # an older single-snapshot layout
                return head
            try:
                if resume:
                    _check_journal(self.journal_path, journal)
                    self._journal = journal
                    return head
                batches = list(_read_journal(self.journal_path, journal))
            except _JournalReplaced:
                time.sleep(0.05)  # a new campaign replaces the store (--overwrite): read the new head
                continue
            self._journal = journal
            return _assemble(head, batches)
        raise StoreError(f"{self.journal_path}: does not belong to {self.path} (an interrupted --overwrite?); "
                         "start over with --overwrite")

    def _read_head(self):
        import h5py

        try:
            with h5py.File(self.path, "r", locking=False) as f:
                version = _schema_version(f)
                if version in LEGACY_SCHEMA_VERSIONS:
                    return _read_state_v1(f), None
                return _read_head(f)
        except (OSError, KeyError) as err:
            raise StoreError(f"{self.path}: not a readable campaign store ({err})") from None

    def write(self, state):
        """Append the rows ``state`` holds that are not yet stored, publish the head, drop those rows."""
        import h5py

        if self.fence is not None:
            self.fence()
        t0 = time.perf_counter()
        directory = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(directory, exist_ok=True)
        batch = collect_batch(state)
        journal = self._append(batch, directory)
        tmp = f"{self.path}.tmp-{os.getpid()}"
        with h5py.File(tmp, "w", locking=False) as f:
            _write_head(f, state, batch, journal)
            f.flush()
            os.fsync(f.id.get_vfd_handle())
        os.replace(tmp, self.path)
        _fsync_dir(directory)
        self._journal = journal
        commit_batch(state, batch)
        self.last_write_s = time.perf_counter() - t0

    def _append(self, batch, directory):
        """Append ``batch`` to the journal (a new journal for a new campaign); returns the new journal info."""
        if self._journal is None:  # a new campaign: the old store (if any, --overwrite) goes first
            for old in (self.path, self.journal_path):
                if os.path.exists(old):
                    os.remove(old)
            jid = uuid.uuid4().hex
            with open(self.journal_path, "wb") as fh:
                fh.write(JOURNAL_MAGIC + jid.encode())
                fh.flush()
                os.fsync(fh.fileno())
            _fsync_dir(directory)
            self._journal = (jid, _JOURNAL_HEADER, 0)
        jid, end, batches = self._journal
        if not len(batch):
            return self._journal
        payload = _encode_batch(batch)
        with open(self.journal_path, "r+b") as fh:
            fh.truncate(end)  # a batch appended by a killed writer whose head was never published
            fh.seek(end)
            fh.write(_FRAME.pack(BATCH_MAGIC, len(payload), zlib.crc32(payload)) + payload)
            fh.flush()
            os.fsync(fh.fileno())
        return jid, end + _FRAME.size + len(payload), batches + 1

    def remove_stale_temporaries(self):
        """Delete ``STORE.tmp-*`` left by a killed writer."""
        directory, base = os.path.split(os.path.abspath(self.path))
        for name in os.listdir(directory):
            if name.startswith(base + ".tmp-"):
                os.remove(os.path.join(directory, name))


def _fsync_dir(directory):
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on directories
        pass
    finally:
        os.close(fd)


class _JournalReplaced(Exception):
    """The journal is not the one the head names (a new campaign is being written)."""


def _check_journal(path, journal):
    """Raise :class:`_JournalReplaced` or StoreError unless ``path`` is the journal ``journal`` names."""
    jid, end, _ = journal
    try:
        with open(path, "rb") as fh:
            header = fh.read(_JOURNAL_HEADER)
            size = os.fstat(fh.fileno()).st_size
    except FileNotFoundError:
        raise StoreError(f"{path}: missing (the store's rows are kept there)") from None
    if header != JOURNAL_MAGIC + jid.encode():
        raise _JournalReplaced
    if size < end:
        raise StoreError(f"{path}: shorter ({size} bytes) than its head says ({end}); the store is damaged")


def _read_journal(path, journal):
    """Decoded batches of ``path`` up to the committed length of ``journal``."""
    _check_journal(path, journal)
    jid, end, count = journal
    out = []
    with open(path, "rb") as fh:
        fh.seek(_JOURNAL_HEADER)
        pos = _JOURNAL_HEADER
        while pos < end:
            frame = fh.read(_FRAME.size)
            magic, n, crc = _FRAME.unpack(frame) if len(frame) == _FRAME.size else (b"", 0, 0)
            # A damaged length must not make us read (or allocate) past the committed end.
            if magic != BATCH_MAGIC or n > end - pos - _FRAME.size:
                raise StoreError(f"{path}: batch {len(out)} at byte {pos} is damaged")
            payload = fh.read(n)
            if len(payload) != n or zlib.crc32(payload) != crc:
                raise StoreError(f"{path}: batch {len(out)} at byte {pos} is damaged")
            out.append(_decode_batch(payload))
            pos += _FRAME.size + n
    if pos != end or len(out) != count:
        raise StoreError(f"{path}: {len(out)} batches in {pos} bytes, the head says {count} in {end}")
    return out


# -- run lock ---------------------------------------------------------------
class LockLost(StoreError):
    """The run lock this run took is no longer its own (another run took it over)."""


class RunLock:
    """``STORE.lock`` naming the writer (host, pid, a random token); stale locks are taken over.

    Stale rule: a lock whose process is dead on this host is replaced
    silently. A lock of a live process, or of another host (whose processes
    cannot be checked from here, e.g. a node that failed under a batch
    scheduler), is refused with a message, unless ``force`` (``--force-unlock``):
    then it is taken over, after saying whose it was. Never waits.

    Fence: the store checks :meth:`check` before every write, so a run whose lock was taken
    over (a requeued job and a late original on another node, both with ``--force-unlock``)
    stops before it writes (:class:`LockLost`) instead of cutting the journal back under the
    other run; :meth:`release` removes the lock only while it is this run's own.
    """

    def __init__(self, store_path, force=False):
        self.path = os.fspath(store_path) + ".lock"
        self.force = force
        self.held = False
        self.taken_from = None  # the owner of a lock taken over with force
        self.token = uuid.uuid4().hex

    def acquire(self):
        info = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time(), "token": self.token}
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._take_over_if_stale()
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump(info, fh)
            self.held = True
            return
        raise StoreError(f"{self.path}: could not take the run lock")

    def _take_over_if_stale(self):
        try:
            with open(self.path) as fh:
                owner = json.load(fh)
        except (OSError, ValueError):
            owner = {}
        host, pid = owner.get("host"), owner.get("pid")
        if host == socket.gethostname() and isinstance(pid, int) and not _alive(pid):
            os.remove(self.path)
            return
        if self.force and not (host == socket.gethostname() and pid == os.getpid()):
            self.taken_from = owner
            os.remove(self.path)
            return
        where = "this host" if host == socket.gethostname() else f"host {host}"
        raise StoreError(
            f"{self.path}: another run (pid {pid} on {where}) holds the run lock of this store; "
            "if that run is dead (e.g. its node failed), run again with --force-unlock"
        )

    def owner(self):
        """The lock file's content ({} when missing or unreadable)."""
        try:
            with open(self.path) as fh:
                owner = json.load(fh)
        except (OSError, ValueError):
            return {}
        return owner if isinstance(owner, dict) else {}

    def check(self):
        """Raise :class:`LockLost` unless the lock file is still this run's (by its token)."""
        if not self.held:
            return
        owner = self.owner()
        if owner.get("token") != self.token:
            self.held = False  # never remove what is not ours
            who = f"pid {owner.get('pid')} on host {owner.get('host')}" if owner else "nobody (the file is gone)"
            raise LockLost(f"{self.path}: this run no longer holds the run lock (it is held by {who}); "
                           "it stops without writing, so the store keeps the other run's checkpoints")

    def release(self):
        if self.held and self.owner().get("token") == self.token:
            try:
                os.remove(self.path)
            except FileNotFoundError:
                pass
        self.held = False


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True



# -- HDF5 layout ------------------------------------------------------------
def _schema_version(f):
    if f.attrs.get("format") != FORMAT:
        raise StoreError("not a ccm-campaign store (no 'format' attribute)")
    version = int(f.attrs["schema_version"])
    if version != SCHEMA_VERSION and version not in LEGACY_SCHEMA_VERSIONS:
        raise StoreError(f"store schema version {version}, this build reads {SCHEMA_VERSION}")
    return version


def _write_identity(f, meta, inputs):
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = SCHEMA_VERSION
    f.attrs["meta_json"] = json.dumps(meta, sort_keys=True)
    for key in ("status", "config_sha256", "physics_sha256", "name"):
        if key in meta:
            f.attrs[key] = meta[key]
    f.create_dataset("config/text", data=meta.get("config_text", ""), dtype=_str_dtype())
    f.create_dataset("config/resolved_json", data=meta.get("config_json", ""), dtype=_str_dtype())
    _write_inputs(f.create_group("inputs"), inputs)


def _write_head(f, state, batch, journal):
    """The head of ``state`` once ``batch`` is appended to ``journal``."""
    _write_identity(f, _head_meta(state, batch), state.inputs)
    f.attrs["journal_id"], f.attrs["journal_bytes"], f.attrs["journal_batches"] = journal
    chains = f.create_group("chains")
    for rec in state.chains:
        g = chains.create_group(f"{rec.chain_id:05d}")
        for key in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
            g.attrs[key] = getattr(rec, key)
        after = _after(rec, batch)
        for key in ("history_stored", "accepted_stored", "accepted_last_step"):
            g.attrs[key] = after[key]
        g.attrs["history_last_json"] = json.dumps(after["history_last"])
        for name in ("best", "detail", "verified", "state"):
            if getattr(rec, name) is not None:
                _write_tree(g.create_group(name), getattr(rec, name))


def _read_head(f):
    meta = json.loads(f.attrs["meta_json"])
    inputs = _read_inputs(f["inputs"])
    journal = (_text(f.attrs["journal_id"]), int(f.attrs["journal_bytes"]), int(f.attrs["journal_batches"]))
    chains = []
    for name in sorted(f["chains"]):
        g = f["chains"][name]
        a = g.attrs
        history, accepted = int(a["history_stored"]), int(a["accepted_stored"])
        chains.append(ChainRecord(
            chain_id=int(a["chain_id"]), scene=int(a["scene"]), target=int(a["target"]),
            replica=int(a["replica"]), budget=int(a["budget"]),
            best=_read_tree(g["best"]) if "best" in g else None,
            detail=_read_tree(g["detail"]) if "detail" in g else None,
            verified=_read_tree(g["verified"]) if "verified" in g else None,
            state=_read_tree(g["state"]) if "state" in g else None,
            done=bool(a["done"]), stop_reason=_text(a["stop_reason"]),
            history_offset=history, history_stored=history, history_last=json.loads(a["history_last_json"]),
            accepted_offset=accepted, accepted_stored=accepted, accepted_last_step=int(a["accepted_last_step"]),
        ))
    return CampaignState(meta, inputs, chains, EvalLog(stored=int(meta.get("n_evaluations", 0)))), journal


def _encode_batch(batch):
    """``batch`` as the bytes of an HDF5 file: ``evaluations/``, ``history/`` and ``accepted/`` tables.

    The history and accepted designs of all chains are one table each, with
    a ``chain`` column (a group per chain would cost a dataset per column
    and chain at every checkpoint); ``history@columns_json`` lists each
    chain's own columns, so a chain never gains another chain's column.
    """
    import h5py

    out = io.BytesIO()
    with h5py.File(out, "w", locking=False) as f:
        _write_columns(f.create_group("evaluations"), batch.evaluations)
        ids = sorted(batch.history)
        own = {str(c): list(batch.history[c]) for c in ids}
        union = list(dict.fromkeys(k for c in ids for k in batch.history[c]))
        table = {"chain": np.concatenate([np.full(len(batch.history[c]["step"]), c, dtype=np.int64) for c in ids]
                                         or [np.zeros(0, dtype=np.int64)])}
        for key in union:
            kind = _kind(next(batch.history[c][key] for c in ids if key in batch.history[c]))
            cells = [v for c in ids
                     for v in batch.history[c].get(key, [fill_value(key)] * len(batch.history[c]["step"]))]
            table[key] = _column_array(cells, kind)
        g = f.create_group("history")
        g.attrs["columns_json"] = json.dumps(own)
        _write_columns(g, table)
        designs = [(c, d) for c in sorted(batch.accepted) for d in batch.accepted[c]]
        columns = _ragged_columns([d for _, d in designs])
        columns["chain"] = np.array([c for c, _ in designs], dtype=np.int64)
        _write_columns(f.create_group("accepted"), columns)
    return out.getvalue()


def _decode_batch(payload):
    import h5py

    with h5py.File(io.BytesIO(payload), "r", locking=False) as f:
        evaluations = {name: _from_h5(f["evaluations"][name][()], EVAL_COLUMNS[name]) for name in EVAL_COLUMNS}
        table = _read_columns(f["history"])
        own = json.loads(f["history"].attrs["columns_json"])
        accepted_columns = _read_columns(f["accepted"])
    history = {}
    for c, keys in own.items():
        rows = table["chain"] == int(c)
        history[int(c)] = {k: table[k][rows] for k in keys}
    accepted = {}
    for c, design in zip(accepted_columns["chain"], _ragged_rows(accepted_columns)):
        accepted.setdefault(int(c), []).append(design)
    return Batch(evaluations, [], history, accepted)


def _assemble(head, batches):
    """The whole campaign: ``head`` (from :func:`_read_head`) with the rows of ``batches`` put back."""
    if batches:
        log = {name: np.concatenate([b.evaluations[name] for b in batches]) for name in EVAL_COLUMNS}
        head.evaluations = EvalLog({name: values.tolist() for name, values in log.items()})
    for rec in head.chains:
        rec.history = _concat_history([b.history[rec.chain_id] for b in batches if rec.chain_id in b.history])
        rec.accepted = [d for b in batches for d in b.accepted.get(rec.chain_id, [])]
        rec.history_offset = rec.accepted_offset = 0
        if rec.state is not None and isinstance(rec.state.get("history"), dict):
            rec.state.pop("history_start", None)
            recent = rec.state["history"]
            for key, values in recent.items():
                if key in rec.history:
                    values = np.asarray(values)
                    rec.state["history"][key] = np.array(rec.history[key], dtype=str if values.dtype.kind in "US"
                                                         else values.dtype)
    return head


def _concat_history(parts):
    """History columns of consecutive batches as one dict of lists (cells a batch lacks filled)."""
    keys = list(dict.fromkeys(k for part in parts for k in part))
    sizes = [len(part["step"]) for part in parts]
    out = {}
    for key in keys:
        pieces = [np.asarray(part[key]) if key in part else np.full(n, fill_value(key))
                  for part, n in zip(parts, sizes)]
        out[key] = np.concatenate(pieces).tolist()
    return out


def _read_state_v1(f):
    """A store of schema version 1 (the whole campaign in one snapshot), as rows not yet in a journal."""
    meta = json.loads(f.attrs["meta_json"])
    inputs = _read_inputs(f["inputs"])
    columns = {name: _from_h5(f["evaluations"][name][()], EVAL_COLUMNS[name]) for name in EVAL_COLUMNS}
    log = EvalLog()
    for i in range(len(columns["eval_id"])):
        log.append(**{name: plain_scalar(columns[name][i]) for name in EVAL_COLUMNS})
    chains = [_read_chain_v1(f["chains"][name]) for name in sorted(f["chains"])]
    return CampaignState(meta, inputs, chains, log)


def _write_inputs(g, inputs):
    for kind in ("scenes", "targets"):
        sub = g.create_group(kind)
        for i, (path, text) in enumerate(inputs.get(kind, [])):
            d = sub.create_dataset(f"{i:03d}", data=text, dtype=_str_dtype())
            d.attrs["path"] = path
    g.attrs["files_json"] = json.dumps(inputs.get("files", {}), sort_keys=True)


def _read_inputs(g):
    out = {"files": json.loads(g.attrs["files_json"])}
    for kind in ("scenes", "targets"):
        out[kind] = [(g[kind][k].attrs["path"], _text(g[kind][k][()])) for k in sorted(g[kind])]
    return out


def _read_chain_v1(g):
    a = g.attrs
    return ChainRecord(
        chain_id=int(a["chain_id"]), scene=int(a["scene"]), target=int(a["target"]),
        replica=int(a["replica"]), budget=int(a["budget"]),
        history={k: [plain_scalar(v) for v in col] for k, col in _read_columns(g["history"]).items()},
        accepted=_ragged_rows(_read_columns(g["accepted"])),
        best=_read_tree(g["best"]) if "best" in g else None,
        detail=_read_tree(g["detail"]) if "detail" in g else None,
        state=_read_tree(g["state"]) if "state" in g else None,
        done=bool(a["done"]), stop_reason=_text(a["stop_reason"]),
    )


def _kind(values):
    """Column dtype from its first cell (history columns are homogeneous by construction)."""
    first = values[0] if len(values) else 0.0
    if isinstance(first, str):
        return "str"
    if isinstance(first, (bool, np.bool_)):
        return "?"
    if isinstance(first, (int, np.integer)):
        return "i8"
    return "f8"


def _ragged_columns(rows):
    """Accepted designs: fixed fields plus concatenated masks and paths with offsets."""
    masks = [np.asarray(r["masks"], dtype=float).reshape(-1, 5) for r in rows]
    paths = [np.asarray(r["path"], dtype=float).reshape(-1, 2) for r in rows]
    return {
        "step": np.array([r["step"] for r in rows], dtype=np.int64),
        "objective": np.array([r["objective"] for r in rows], dtype=float),
        "load": np.array([r["load"] for r in rows], dtype=float),
        "masks": np.concatenate(masks) if masks else np.zeros((0, 5)),
        "mask_offsets": np.cumsum([0] + [len(m) for m in masks]).astype(np.int64),
        "path": np.concatenate(paths) if paths else np.zeros((0, 2)),
        "path_offsets": np.cumsum([0] + [len(p) for p in paths]).astype(np.int64),
    }


def _ragged_rows(c):
    mo, po = c["mask_offsets"], c["path_offsets"]
    return [
        {
            "step": int(c["step"][i]), "objective": float(c["objective"][i]), "load": float(c["load"][i]),
            "masks": c["masks"][mo[i]:mo[i + 1]], "path": c["path"][po[i]:po[i + 1]],
        }
        for i in range(len(c["step"]))
    ]


def _write_columns(g, columns):
    g.attrs["order"] = json.dumps(list(columns))
    for name, values in columns.items():
        if values.dtype == object:
            g.create_dataset(name, data=values.astype(str).tolist() if len(values) else [], dtype=_str_dtype(),
                             shape=(len(values),))
        else:
            g.create_dataset(name, data=values)


def _read_columns(g):
    return {name: _from_h5(g[name][()], None) for name in json.loads(g.attrs["order"])}


def _column_array(values, kind):
    if kind == "str":
        return np.array([str(v) for v in values], dtype=object)
    return np.array(values, dtype=kind)


def _from_h5(values, kind):
    """Datasets of text come back as bytes; turn them into str objects."""
    if isinstance(values, np.ndarray) and values.dtype == object:
        return np.array([_text(v) for v in values], dtype=object)
    if kind == "str" and isinstance(values, np.ndarray):
        return values.astype(str).astype(object)
    return values


def plain_scalar(v):
    """A numpy scalar or bytes as the plain Python value (str for text)."""
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.str_):
        return str(v)
    return _text(v)


def _text(v):
    return v.decode("utf-8") if isinstance(v, bytes) else v


def _str_dtype():
    import h5py

    return h5py.string_dtype("utf-8")


# -- generic trees (chain state dicts, best design, detail) ------------------
def _write_tree(g, obj):
    """Write a dict/list of arrays and plain scalars so that it reads back exactly.

    Arrays become datasets, numpy scalars 0-d datasets, and Python scalars
    (int of any size, float, bool, str, None) one JSON attribute per group;
    JSON keeps floats exact through ``repr``.
    """
    items = obj.items() if isinstance(obj, dict) else enumerate(obj)
    g.attrs["kind"] = "dict" if isinstance(obj, dict) else type(obj).__name__
    order, scalars = [], {}
    for key, value in items:
        name = str(key)
        if isinstance(obj, dict) and not isinstance(key, str):
            raise TypeError(f"state keys must be str, got {key!r}")
        order.append(name)
        safe = name.replace("/", "%2F") or "%EMPTY"
        if isinstance(value, (dict, list, tuple)):
            _write_tree(g.create_group(safe), value)
        elif isinstance(value, np.ndarray) and value.dtype.kind == "U":
            # h5py has no fixed-width unicode type: store as UTF-8 text, mark it
            d = g.create_dataset(safe, data=value.astype(object), dtype=_str_dtype())
            d.attrs["unicode"] = True
        elif isinstance(value, (np.ndarray, np.generic)):
            if np.asarray(value).dtype == object:
                raise TypeError(f"cannot store object array {name!r}")
            g.create_dataset(safe, data=value)
        elif value is None or isinstance(value, (bool, int, float, str)):
            scalars[name] = value
        else:
            raise TypeError(f"cannot store {type(value).__name__} at {name!r}")
    g.attrs["order"] = json.dumps(order)
    g.attrs["scalars"] = json.dumps(scalars)


def _read_tree(g):
    order = json.loads(g.attrs["order"])
    scalars = json.loads(g.attrs["scalars"])
    values = []
    for name in order:
        if name in scalars:
            values.append(scalars[name])
            continue
        node = g[name.replace("/", "%2F") or "%EMPTY"]
        if hasattr(node, "keys"):
            values.append(_read_tree(node))
        elif node.attrs.get("unicode", False):
            values.append(node.asstr()[()].astype(str))
        else:
            values.append(node[()])  # ndarray, or a numpy scalar for 0-d datasets
    kind = _text(g.attrs["kind"])
    if kind == "dict":
        return dict(zip(order, values))
    return tuple(values) if kind == "tuple" else values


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
