"""Reader of schema version 1: the whole campaign in one HDF5 snapshot, rewritten at every checkpoint.

A resumed run turns such a store into the current layout (its rows go into a new journal).
"""

from __future__ import annotations

import json

from campaign.service.store_codec import as_text, from_h5, plain_scalar, ragged_rows, read_columns, read_inputs, read_tree
from campaign.service.store_model import EVAL_COLUMNS, CampaignState, ChainRecord, EvalLog


def read_state_v1(f):
    """A store of schema version 1 (the whole campaign in one snapshot), as rows not yet in a journal."""
    meta = json.loads(f.attrs["meta_json"])
    inputs = read_inputs(f["inputs"])
    columns = {name: from_h5(f["evaluations"][name][()], EVAL_COLUMNS[name]) for name in EVAL_COLUMNS}
    log = EvalLog()
    for i in range(len(columns["eval_id"])):
        log.append(**{name: plain_scalar(columns[name][i]) for name in EVAL_COLUMNS})
    chains = [_read_chain_v1(f["chains"][name]) for name in sorted(f["chains"])]
    return CampaignState(meta, inputs, chains, log)


def _read_chain_v1(g):
    a = g.attrs
    return ChainRecord(
        chain_id=int(a["chain_id"]), scene=int(a["scene"]), target=int(a["target"]),
        replica=int(a["replica"]), budget=int(a["budget"]),
        history={k: [plain_scalar(v) for v in col] for k, col in read_columns(g["history"]).items()},
        accepted=ragged_rows(read_columns(g["accepted"])),
        best=read_tree(g["best"]) if "best" in g else None,
        detail=read_tree(g["detail"]) if "detail" in g else None,
        state=read_tree(g["state"]) if "state" in g else None,
        done=bool(a["done"]), stop_reason=as_text(a["stop_reason"]),
    )
