"""The head ``STORE``: identity, inputs, per chain its state and best design, the journal's committed length.

Layout in ``docs/store.md``; the head is small and replaced as a whole at every checkpoint:
encoded in memory (:func:`encode_head`; the journal keeps a copy of those bytes), then
published (:func:`publish_head`): written to ``STORE.tmp-<pid>`` with the journal's committed
length filled in, fsynced and renamed over ``STORE``, so the previous head stays until the
new one is complete.
"""

from __future__ import annotations

import io
import json
import os

from campaign.service.journal import fsync_dir
from campaign.service.store_codec import as_text, read_inputs, read_tree, str_dtype, write_inputs, write_tree
from campaign.service.store_model import CampaignState, ChainRecord, EvalLog, StoreError, after_batch, head_meta

#: Version of the layout; bump on any incompatible change. (A batch's ``head_copy`` is an
#: addition that readers of version 2 ignore.)
SCHEMA_VERSION = 2
#: Older layouts this build still reads (1: the whole campaign in one snapshot).
LEGACY_SCHEMA_VERSIONS = (1,)
#: Value of the root attribute ``format``.
FORMAT = "ccm-campaign-store"


def schema_version(f):
    if f.attrs.get("format") != FORMAT:
        raise StoreError("not a ccm-campaign store (no 'format' attribute)")
    version = int(f.attrs["schema_version"])
    if version != SCHEMA_VERSION and version not in LEGACY_SCHEMA_VERSIONS:
        raise StoreError(f"store schema version {version}, this build reads {SCHEMA_VERSION}")
    return version


def write_identity(f, meta, inputs):
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = SCHEMA_VERSION
    f.attrs["meta_json"] = json.dumps(meta, sort_keys=True)
    for key in ("status", "config_sha256", "physics_sha256", "name"):
        if key in meta:
            f.attrs[key] = meta[key]
    f.create_dataset("config/text", data=meta.get("config_text", ""), dtype=str_dtype())
    f.create_dataset("config/resolved_json", data=meta.get("config_json", ""), dtype=str_dtype())
    write_inputs(f.create_group("inputs"), inputs)


def write_head(f, state, batch, journal):
    """The head of ``state`` once ``batch`` is appended to ``journal``."""
    write_identity(f, head_meta(state, batch), state.inputs)
    f.attrs["journal_id"], f.attrs["journal_bytes"], f.attrs["journal_batches"] = journal
    chains = f.create_group("chains")
    for rec in state.chains:
        g = chains.create_group(f"{rec.chain_id:05d}")
        for key in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
            g.attrs[key] = getattr(rec, key)
        after = after_batch(rec, batch)
        for key in ("history_stored", "accepted_stored", "accepted_last_step"):
            g.attrs[key] = after[key]
        g.attrs["history_last_json"] = json.dumps(after["history_last"])
        for name in ("best", "detail", "verified", "state"):
            if getattr(rec, name) is not None:
                write_tree(g.create_group(name), getattr(rec, name))


def read_head(f):
    meta = json.loads(f.attrs["meta_json"])
    inputs = read_inputs(f["inputs"])
    journal = (as_text(f.attrs["journal_id"]), int(f.attrs["journal_bytes"]), int(f.attrs["journal_batches"]))
    chains = []
    for name in sorted(f["chains"]):
        g = f["chains"][name]
        a = g.attrs
        history, accepted = int(a["history_stored"]), int(a["accepted_stored"])
        chains.append(ChainRecord(
            chain_id=int(a["chain_id"]), scene=int(a["scene"]), target=int(a["target"]),
            replica=int(a["replica"]), budget=int(a["budget"]),
            best=read_tree(g["best"]) if "best" in g else None,
            detail=read_tree(g["detail"]) if "detail" in g else None,
            verified=read_tree(g["verified"]) if "verified" in g else None,
            state=read_tree(g["state"]) if "state" in g else None,
            done=bool(a["done"]), stop_reason=as_text(a["stop_reason"]),
            history_offset=history, history_stored=history, history_last=json.loads(a["history_last_json"]),
            accepted_offset=accepted, accepted_stored=accepted, accepted_last_step=int(a["accepted_last_step"]),
        ))
    return CampaignState(meta, inputs, chains, EvalLog(stored=int(meta.get("n_evaluations", 0)))), journal


def encode_head(state, batch, jid):
    """The head of ``state`` once ``batch`` is stored, as the bytes of an HDF5 file; its journal
    length and batch count are left at 0 (:func:`publish_head` fills them in)."""
    import h5py

    out = io.BytesIO()
    with h5py.File(out, "w", locking=False) as f:
        write_head(f, state, batch, (jid, 0, 0))
    return out.getvalue()


def publish_head(path, image, journal, before_rename=None):
    """Put the head ``image`` in place at ``path`` naming ``journal`` (id, committed bytes, batches).

    Written to ``path.tmp-<pid>``, its journal attributes set, fsynced and renamed over
    ``path`` (atomic on POSIX), then the directory is fsynced: a reader or a crash sees the
    previous head or this one, never a part. ``before_rename()``, if given, runs once the
    new head is durable and before it replaces the old one.
    """
    import h5py

    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(image)
    with h5py.File(tmp, "r+", locking=False) as f:
        for key, value in zip(("journal_id", "journal_bytes", "journal_batches"), journal):
            f.attrs[key] = value
    fd = os.open(tmp, os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    if before_rename is not None:
        before_rename()
    os.replace(tmp, path)
    fsync_dir(os.path.dirname(os.path.abspath(path)))
