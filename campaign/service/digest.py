"""A hash of everything deterministic in a campaign store.

Two stores with the same digest hold bit-identical trajectories: the same
physics config, per-chain histories, accepted and best designs with their
paths, mesh and contact of the best designs and their verification analyses,
final chain states, and the outcome (status, objective) of every evaluation a chain consumed.

Left out, because they depend on timing or on the number of workers: wall
times, worker ids, evaluation ids, failure message texts, checkpoint
counters, and evaluations that were speculative and then discarded.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np

#: Bump when the digest's definition changes (it is part of the hash).
DIGEST_VERSION = 1

#: History columns that are not deterministic.
NONDETERMINISTIC_HISTORY = ("wall_time",)
#: Keys of a best design's verification that are not deterministic (a failure's text, CPU time).
NONDETERMINISTIC_VERIFIED = ("message", "cpu_s")


def digest(state):
    """Hex SHA-256 of the deterministic content of a :class:`CampaignState`."""
    h = hashlib.sha256()
    _feed(h, ("ccm-campaign digest", DIGEST_VERSION, state.meta.get("physics_sha256", "")))
    for rec in sorted(state.chains, key=lambda r: r.chain_id):
        _feed(h, _chain_content(rec))
    _feed(h, _consumed_evaluations(state.evaluations.arrays()))
    return h.hexdigest()


def _chain_content(rec):
    history = {k: v for k, v in rec.history.items() if k not in NONDETERMINISTIC_HISTORY}
    content = {
        "id": (rec.chain_id, rec.scene, rec.target, rec.replica, rec.budget),
        "done": (rec.done, rec.stop_reason),
        "history": history,
        "accepted": rec.accepted,
        "best": rec.best,
        "detail": rec.detail,
        "state": rec.state,
    }
    if rec.verified is not None:  # absent: the digest of a store without verification is unchanged
        content["verified"] = {k: v for k, v in rec.verified.items() if k not in NONDETERMINISTIC_VERIFIED}
    return content


def _consumed_evaluations(cols):
    used = np.asarray(cols["used"], dtype=bool)
    chain, step = cols["chain"][used], cols["step"][used]
    order = np.lexsort((step, chain))
    return {
        "chain": chain[order],
        "step": step[order],
        "status": [str(s) for s in np.asarray(cols["status"], dtype=object)[used][order]],
        "objective": cols["objective"][used][order],
    }


def _feed(h, obj):
    """Type-tagged, order-stable encoding of plain data and arrays."""
    if obj is None:
        h.update(b"N")
    elif isinstance(obj, (bool, np.bool_)):
        h.update(b"T" if obj else b"F")
    elif isinstance(obj, (int, np.integer)):
        h.update(b"i" + str(int(obj)).encode() + b";")
    elif isinstance(obj, (float, np.floating)):
        h.update(b"f" + struct.pack("<d", float(obj)))
    elif isinstance(obj, str):
        raw = obj.encode("utf-8")
        h.update(b"s" + str(len(raw)).encode() + b":" + raw)
    elif isinstance(obj, bytes):
        _feed(h, obj.decode("utf-8"))
    elif isinstance(obj, dict):
        h.update(b"{" + str(len(obj)).encode() + b":")
        for key in sorted(obj, key=str):
            _feed(h, str(key))
            _feed(h, obj[key])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[" + str(len(obj)).encode() + b":")
        for item in obj:
            _feed(h, item)
        h.update(b"]")
    elif isinstance(obj, np.ndarray):
        _feed_array(h, obj)
    else:
        raise TypeError(f"cannot digest {type(obj).__name__}")


def _feed_array(h, a):
    if a.dtype.kind in "OUS":
        _feed(h, [x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in a.ravel()])
        _feed(h, list(a.shape))
        return
    # Integers and floats by value and shape; the exact dtype width does not
    # matter (a store may widen int32 to int64), the values do.
    kind = {"b": "?", "i": "<i8", "u": "<i8", "f": "<f8"}.get(a.dtype.kind)
    if kind is None:
        raise TypeError(f"cannot digest array of dtype {a.dtype}")
    h.update(b"a" + kind.encode() + str(a.shape).encode())
    h.update(np.ascontiguousarray(a, dtype=kind).tobytes())
