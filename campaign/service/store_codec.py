"""HDF5 encoding of the store's pieces: column tables, ragged designs, generic trees, inputs, batches.

Everything here maps plain Python and numpy values to HDF5 groups and back exactly (floats
and integers of any size round-trip bit for bit); the head and the journal
(:mod:`~campaign.service.store_head`, :mod:`~campaign.service.journal`) are built from it.
"""

from __future__ import annotations

import io
import json

import numpy as np

from campaign.service.store_model import EVAL_COLUMNS, Batch, column_array, fill_value

def encode_batch(batch, head_copy=None):
    """``batch`` as the bytes of an HDF5 file: ``evaluations/``, ``history/`` and ``accepted/`` tables,
    and ``head_copy`` (bytes: the zlib-compressed head this checkpoint publishes) if given.

    The history and accepted designs of all chains are one table each, with
    a ``chain`` column (a group per chain would cost a dataset per column
    and chain at every checkpoint); ``history@columns_json`` lists each
    chain's own columns, so a chain never gains another chain's column.
    """
    import h5py

    out = io.BytesIO()
    with h5py.File(out, "w", locking=False) as f:
        write_columns(f.create_group("evaluations"), batch.evaluations)
        ids = sorted(batch.history)
        own = {str(c): list(batch.history[c]) for c in ids}
        union = list(dict.fromkeys(k for c in ids for k in batch.history[c]))
        table = {"chain": np.concatenate([np.full(len(batch.history[c]["step"]), c, dtype=np.int64) for c in ids]
                                         or [np.zeros(0, dtype=np.int64)])}
        for key in union:
            kind = column_kind(next(batch.history[c][key] for c in ids if key in batch.history[c]))
            cells = [v for c in ids
                     for v in batch.history[c].get(key, [fill_value(key)] * len(batch.history[c]["step"]))]
            table[key] = column_array(cells, kind)
        g = f.create_group("history")
        g.attrs["columns_json"] = json.dumps(own)
        write_columns(g, table)
        designs = [(c, d) for c in sorted(batch.accepted) for d in batch.accepted[c]]
        columns = ragged_columns([d for _, d in designs])
        columns["chain"] = np.array([c for c, _ in designs], dtype=np.int64)
        write_columns(f.create_group("accepted"), columns)
        if head_copy is not None:
            f.create_dataset("head_copy", data=np.frombuffer(head_copy, dtype=np.uint8))
    return out.getvalue()


def batch_head_copy(payload):
    """The compressed head copy a batch payload holds (None if it holds none)."""
    import h5py

    with h5py.File(io.BytesIO(payload), "r", locking=False) as f:
        return f["head_copy"][()].tobytes() if "head_copy" in f else None


def decode_batch(payload):
    import h5py

    with h5py.File(io.BytesIO(payload), "r", locking=False) as f:
        evaluations = {name: from_h5(f["evaluations"][name][()], EVAL_COLUMNS[name]) for name in EVAL_COLUMNS}
        table = read_columns(f["history"])
        own = json.loads(f["history"].attrs["columns_json"])
        accepted_columns = read_columns(f["accepted"])
    history = {}
    for c, keys in own.items():
        rows = table["chain"] == int(c)
        history[int(c)] = {k: table[k][rows] for k in keys}
    accepted = {}
    for c, design in zip(accepted_columns["chain"], ragged_rows(accepted_columns)):
        accepted.setdefault(int(c), []).append(design)
    return Batch(evaluations, [], history, accepted)


def write_inputs(g, inputs):
    for kind in ("scenes", "targets"):
        sub = g.create_group(kind)
        for i, (path, text) in enumerate(inputs.get(kind, [])):
            d = sub.create_dataset(f"{i:03d}", data=text, dtype=str_dtype())
            d.attrs["path"] = path
    g.attrs["files_json"] = json.dumps(inputs.get("files", {}), sort_keys=True)


def read_inputs(g):
    out = {"files": json.loads(g.attrs["files_json"])}
    for kind in ("scenes", "targets"):
        out[kind] = [(g[kind][k].attrs["path"], as_text(g[kind][k][()])) for k in sorted(g[kind])]
    return out


def column_kind(values):
    """Column dtype from its first cell (history columns are homogeneous by construction)."""
    first = values[0] if len(values) else 0.0
    if isinstance(first, str):
        return "str"
    if isinstance(first, (bool, np.bool_)):
        return "?"
    if isinstance(first, (int, np.integer)):
        return "i8"
    return "f8"


def ragged_columns(rows):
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


def ragged_rows(c):
    mo, po = c["mask_offsets"], c["path_offsets"]
    return [
        {
            "step": int(c["step"][i]), "objective": float(c["objective"][i]), "load": float(c["load"][i]),
            "masks": c["masks"][mo[i]:mo[i + 1]], "path": c["path"][po[i]:po[i + 1]],
        }
        for i in range(len(c["step"]))
    ]


def write_columns(g, columns):
    g.attrs["order"] = json.dumps(list(columns))
    for name, values in columns.items():
        if values.dtype == object:
            g.create_dataset(name, data=values.astype(str).tolist() if len(values) else [], dtype=str_dtype(),
                             shape=(len(values),))
        else:
            g.create_dataset(name, data=values)


def read_columns(g):
    return {name: from_h5(g[name][()], None) for name in json.loads(g.attrs["order"])}


def from_h5(values, kind):
    """Datasets of text come back as bytes; turn them into str objects."""
    if isinstance(values, np.ndarray) and values.dtype == object:
        return np.array([as_text(v) for v in values], dtype=object)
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
    return as_text(v)


def as_text(v):
    return v.decode("utf-8") if isinstance(v, bytes) else v


def str_dtype():
    import h5py

    return h5py.string_dtype("utf-8")


# -- generic trees (chain state dicts, best design, detail) ------------------
def write_tree(g, obj):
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
            write_tree(g.create_group(safe), value)
        elif isinstance(value, np.ndarray) and value.dtype.kind == "U":
            # h5py has no fixed-width unicode type: store as UTF-8 text, mark it
            d = g.create_dataset(safe, data=value.astype(object), dtype=str_dtype())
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


def read_tree(g):
    order = json.loads(g.attrs["order"])
    scalars = json.loads(g.attrs["scalars"])
    values = []
    for name in order:
        if name in scalars:
            values.append(scalars[name])
            continue
        node = g[name.replace("/", "%2F") or "%EMPTY"]
        if hasattr(node, "keys"):
            values.append(read_tree(node))
        elif node.attrs.get("unicode", False):
            values.append(node.asstr()[()].astype(str))
        else:
            values.append(node[()])  # ndarray, or a numpy scalar for 0-d datasets
    kind = as_text(g.attrs["kind"])
    if kind == "dict":
        return dict(zip(order, values))
    return tuple(values) if kind == "tuple" else values
