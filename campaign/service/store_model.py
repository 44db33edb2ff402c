"""The campaign as the master holds it, and the rows one checkpoint appends (no file format here).

:class:`CampaignState` (metadata, inputs, one :class:`ChainRecord` per chain and the
:class:`EvalLog`) is what the scheduler updates and the stores write; :class:`Batch` is what
one checkpoint adds to the journal (:func:`collect_batch`), and :func:`commit_batch` drops
those rows from the writer's memory once they are stored.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
import math

import numpy as np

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
        return {name: column_array(values, EVAL_COLUMNS[name]) for name, values in self.columns.items()}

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


# -- batches: what one checkpoint appends -------------------------------------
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
    evaluations = {name: column_array([log.columns[name][i] for i in rows], kind)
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


def after_batch(rec, batch):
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
        after = after_batch(rec, batch)
        rec.history = {}
        rec.accepted = []
        rec.history_offset = after["history_stored"]
        rec.accepted_offset = after["accepted_stored"]
        for key, value in after.items():
            setattr(rec, key, value)
    state.evaluations._dropped(batch.rows)


def head_meta(state, batch):
    return {**state.meta, "n_evaluations": state.evaluations.stored + len(batch.rows)}


def assemble(head, batches):
    """The whole campaign: ``head`` (from :func:`read_head`) with the rows of ``batches`` put back."""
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


def column_array(values, kind):
    if kind == "str":
        return np.array([str(v) for v in values], dtype=object)
    return np.array(values, dtype=kind)
