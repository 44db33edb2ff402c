"""The results store: one HDF5 file, published atomically, written by the master only.

The master keeps the whole campaign in memory as a :class:`CampaignState`
and, at every checkpoint, writes it to ``STORE.tmp-<pid>``, flushes and
fsyncs it, and renames it over ``STORE`` (then fsyncs the directory). So:

* after ``kill -9`` at any moment, ``STORE`` is the last complete checkpoint
  (the half-written temporary file is ignored and removed by the next run);
* a reader (``report``) opens only published, closed files and never takes a
  lock the writer needs: the writer never reopens ``STORE``;
* no ``h5clear``, SWMR or file locking is needed, which also suits NFS.

Why not SWMR: with h5py 3.16 / HDF5 2.0.0 here, a SWMR reader could not open
a 2-D resizable dataset of a live or killed writer ("invalid dataset size,
likely file corruption"), and a killed SWMR file cannot be reopened for
writing without ``h5clear`` (not shipped with h5py). See ``docs/store.md``.

Two implementations share one interface (``exists``, ``read``, ``write``):
:class:`HDF5Store` and :class:`MemoryStore` (for tests).
"""

from __future__ import annotations

import copy
import json
import math
import os
import socket
import time
from dataclasses import dataclass, field

import numpy as np

#: Version of the layout below; bump on any incompatible change.
SCHEMA_VERSION = 1
#: Value of the root attribute ``format``.
FORMAT = "ccm-campaign-store"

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
    """Append-only, column-oriented per-evaluation log."""

    def __init__(self, columns=None):
        self.columns = {name: list(columns[name]) if columns else [] for name in EVAL_COLUMNS}

    def __len__(self):
        return len(self.columns["eval_id"])

    def append(self, **row):
        for name in EVAL_COLUMNS:
            self.columns[name].append(row[name])

    def arrays(self):
        """Columns as numpy arrays (text columns as object arrays of str)."""
        return {name: _column_array(values, EVAL_COLUMNS[name]) for name, values in self.columns.items()}


@dataclass
class ChainRecord:
    """Everything the store keeps about one chain.

    Attributes
    ----------
    chain_id, scene, target, replica : int
    budget : int
        Step budget the chain runs to.
    history : dict of list
        Columns with one entry per consumed step: ``step``, ``status``,
        ``objective``, ``accepted``, ``current_objective``, ``best_objective``,
        ``epoch``, ``wall_time``, ``terms.<term>``, ``current.<term>``,
        ``best.<term>`` and cumulative ``n_<status>`` counts. Always
        rectangular: a cell a step did not have is NaN (counts: 0).
    accepted : list of dict
        Every accepted design: ``step``, ``objective``, ``masks``, ``load``, ``path``.
    best : dict or None
        ``step``, ``objective``, ``terms``, ``masks``, ``load``, ``path``.
    detail : dict or None
        Mesh, displacements and contact history of the best design (arrays).
    state : dict or None
        ``chain.state_dict()`` at the checkpoint, for resume.
    done : bool
    stop_reason : str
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
    state: dict | None = None
    done: bool = False
    stop_reason: str = ""

    @property
    def steps(self):
        """Consumed steps recorded in the history."""
        return len(self.history.get("step", ()))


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


# -- implementations --------------------------------------------------------
class MemoryStore:
    """Keeps deep copies in memory; same behaviour as :class:`HDF5Store`."""

    def __init__(self):
        self._state = None
        self.writes = 0

    def exists(self):
        return self._state is not None

    def read(self):
        if self._state is None:
            raise StoreError("memory store is empty")
        return copy.deepcopy(self._state)

    def write(self, state):
        self._state = copy.deepcopy(state)
        self.writes += 1


class HDF5Store:
    """An HDF5 file rewritten atomically at every checkpoint (see module docstring)."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self.last_write_s = 0.0

    def exists(self):
        return os.path.exists(self.path)

    def read(self):
        import h5py

        try:
            with h5py.File(self.path, "r", locking=False) as f:
                return _read_state(f)
        except (OSError, KeyError) as err:
            raise StoreError(f"{self.path}: not a readable campaign store ({err})") from None

    def write(self, state):
        import h5py

        t0 = time.perf_counter()
        directory = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(directory, exist_ok=True)
        tmp = f"{self.path}.tmp-{os.getpid()}"
        with h5py.File(tmp, "w", locking=False) as f:
            _write_state(f, state)
            f.flush()
            os.fsync(f.id.get_vfd_handle())
        os.replace(tmp, self.path)
        _fsync_dir(directory)
        self.last_write_s = time.perf_counter() - t0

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


# -- run lock ---------------------------------------------------------------
class RunLock:
    """``STORE.lock`` naming the writer (host, pid); stale locks are taken over.

    Stale rule: a lock whose process is dead on this host is replaced
    silently. A lock of a live process, or of another host (whose processes
    cannot be checked from here, e.g. a node that failed under a batch
    scheduler), is refused with a message, unless ``force`` (``--force-unlock``):
    then it is taken over, after saying whose it was. Never waits.
    """

    def __init__(self, store_path, force=False):
        self.path = os.fspath(store_path) + ".lock"
        self.force = force
        self.held = False
        self.taken_from = None  # the owner of a lock taken over with force

    def acquire(self):
        info = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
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

    def release(self):
        if self.held:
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
def _write_state(f, state):
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = SCHEMA_VERSION
    f.attrs["meta_json"] = json.dumps(state.meta, sort_keys=True)
    for key in ("status", "config_sha256", "physics_sha256", "name"):
        if key in state.meta:
            f.attrs[key] = state.meta[key]
    f.create_dataset("config/text", data=state.meta.get("config_text", ""), dtype=_str_dtype())
    f.create_dataset("config/resolved_json", data=state.meta.get("config_json", ""), dtype=_str_dtype())
    _write_inputs(f.create_group("inputs"), state.inputs)
    _write_columns(f.create_group("evaluations"), state.evaluations.arrays())
    chains = f.create_group("chains")
    for rec in state.chains:
        _write_chain(chains.create_group(f"{rec.chain_id:05d}"), rec)


def _read_state(f):
    if f.attrs.get("format") != FORMAT:
        raise StoreError("not a ccm-campaign store (no 'format' attribute)")
    version = int(f.attrs["schema_version"])
    if version != SCHEMA_VERSION:
        raise StoreError(f"store schema version {version}, this build reads {SCHEMA_VERSION}")
    meta = json.loads(f.attrs["meta_json"])
    inputs = _read_inputs(f["inputs"])
    columns = {name: _from_h5(f["evaluations"][name][()], EVAL_COLUMNS[name]) for name in EVAL_COLUMNS}
    chains = [_read_chain(f["chains"][name]) for name in sorted(f["chains"])]
    return CampaignState(meta, inputs, chains, EvalLog(columns))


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


def _write_chain(g, rec):
    for key in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
        g.attrs[key] = getattr(rec, key)
    _write_columns(g.create_group("history"), {k: _column_array(v, _kind(v)) for k, v in rec.history.items()})
    _write_columns(g.create_group("accepted"), _ragged_columns(rec.accepted))
    if rec.best is not None:
        _write_tree(g.create_group("best"), rec.best)
    if rec.detail is not None:
        _write_tree(g.create_group("detail"), rec.detail)
    if rec.state is not None:
        _write_tree(g.create_group("state"), rec.state)


def _read_chain(g):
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
    """``name: old -> new`` for every package whose version differs (empty if none)."""
    return [f"{k}: {recorded.get(k) or '-'} -> {current.get(k) or '-'}"
            for k in sorted(set(recorded) | set(current)) if recorded.get(k) != current.get(k)]


def package_versions():
    """Versions of the packages that decide the numbers (for the store's metadata)."""
    import importlib.metadata
    import platform

    out = {"python": platform.python_version()}
    for name in ("ccm-campaign", "numpy", "scipy", "numba", "h5py", "mpi4py"):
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
