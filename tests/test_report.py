"""``ccm-campaign report``: numbers equal to the store's, JSON, interrupted stores, --follow, figures, HTML.

Two small stores are made once per session: a synthetic one (4 chains, with
injected failures) and a real-solver one on a 12 x 3 cell strip that presses
on a scene disc (contact), both in about two seconds. The store is read with
h5py directly in the checks, not through ``campaign.service.store``.
"""

import io
import json
import math
import os
import signal
import subprocess
import time
from collections import Counter

import h5py
import numpy as np
import pytest
import yaml

from campaign.cli import report as cli_report

from campaign.cli import run as cli_run

from campaign.report import summary as report

from campaign.report import figures as report_figures
from campaign.service.store import HDF5Store
from helpers import CAMPAIGN, config_path, steps_in, wait_for

STRIP_WIDTH = 12 * math.sqrt(3.0)
TIMEOUT = 120


def write_synthetic(tmp_path, name="syn", steps=12, cost=0.0, **sections):
    data = {
        "version": 1, "name": name, "seed": 5, "evaluator": "synthetic",
        "chains": {"scenes": [config_path("scenes", "small.yaml")],
                   "targets": [config_path("targets", "kink1_mid_45.yaml"), config_path("targets", "kink2_jog.yaml")],
                   "replicas": 2},
        "stopping": {"steps": steps},
        "synthetic": {"cost_s": cost, "jitter": 0.5, "fault": "raise", "fault_fraction": 0.25},
        "store": {"checkpoint_interval_s": 0.2},
        "progress": {"mode": "quiet"},
        "output": str(tmp_path / f"{name}.h5"),
    }
    data.update(sections)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path), data["output"]


def write_strip_campaign(tmp_path, steps=8):
    """A real-solver campaign on a clamped strip whose tip is pushed onto a scene disc."""
    scene = {
        "name": "strip",
        "domain": {"cells_x": 12, "cells_y": 3, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.9, 6.0], "fix": "xy"}],
        "input": {"point": [STRIP_WIDTH, 2.25], "direction": [0.0, -1.0]},
        "output": {"point": [STRIP_WIDTH, 2.25]},
        "obstacles": [{"center": [STRIP_WIDTH - 3.0, -1.8], "radius": 1.2}],
        "fidelity": {"load_steps": 10},
        "design_space": {"grid": [3, 1], "radius": [0.1, 1.5], "factor": [0.0, 0.5], "load": [-200.0, 200.0]},
    }
    design = {"masks": [[5.0, 2.25, 0.1, 0, 0.0], [10.392, 2.25, 1.3, 0, 0.0], [15.0, 2.25, 0.1, 0, 0.0]],
              "load": 60.0}
    (tmp_path / "strip.yaml").write_text(yaml.safe_dump(scene))
    (tmp_path / "strip-initial.yaml").write_text(yaml.safe_dump(design))
    data = {
        "version": 1, "name": "strip", "seed": 3, "evaluator": "solver",
        "chains": {"scenes": ["strip.yaml"], "targets": [config_path("targets", "kink1_mid_45.yaml")],
                   "replicas": 2},
        "initial": {"file": "strip-initial.yaml"},
        "stopping": {"steps": steps},
        "progress": {"mode": "quiet"},
        "output": str(tmp_path / "strip.h5"),
    }
    path = tmp_path / "strip-campaign.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path), data["output"]


@pytest.fixture(scope="session")
def synthetic_store(tmp_path_factory):
    cfg, out = write_synthetic(tmp_path_factory.mktemp("synthetic"))
    assert cli_run.main([cfg, "--serial"]) == 0
    return out


@pytest.fixture(scope="session")
def solver_store(tmp_path_factory):
    cfg, out = write_strip_campaign(tmp_path_factory.mktemp("solver"))
    assert cli_run.main([cfg, "--serial"]) == 0
    return out


def run_json(capsys, *argv):
    capsys.readouterr()
    assert cli_report.main(list(argv)) == 0
    return json.loads(capsys.readouterr().out, parse_constant=_no_constants)


def _no_constants(name):
    raise AssertionError(f"report --json printed {name}: not strict JSON")


def journal_batches(path):
    """The journal's committed batches read by hand (docs/store.md), each as an open h5py file."""
    import io
    import struct

    with h5py.File(path, "r", locking=False) as head, open(path + ".journal", "rb") as fh:
        fh.seek(40)
        while fh.tell() < head.attrs["journal_bytes"]:
            magic, n, _ = struct.unpack("<8sQI", fh.read(20))
            assert magic == b"CCMBATCH"
            with h5py.File(io.BytesIO(fh.read(n)), "r") as batch:
                yield batch


def raw_batches(path):
    """(history by chain, number of evaluation rows) of the journal read by hand."""
    history, n_eval = {}, 0
    for batch in journal_batches(path):
        n_eval += len(batch["evaluations/eval_id"])
        chain = batch["history/chain"][()]
        for name in ("step", "objective", "status", "accepted", "best_objective"):
            for c in np.unique(chain):
                history.setdefault(int(c), {}).setdefault(name, []).extend(batch["history"][name][chain == c])
    return history, n_eval


def raw_evaluations(path):
    """Status, start and end time (s) of every evaluation row of the journal, read by hand."""
    status, start, end = [], [], []
    for batch in journal_batches(path):
        status += [v.decode() for v in batch["evaluations/status"][()]]
        start += list(batch["evaluations/t_start"][()])
        end += list(batch["evaluations/t_end"][()])
    return np.array(status), np.array(start), np.array(end)


def raw_chains(path):
    """The chains as h5py reads them: attributes, history columns, best scalars and terms."""
    out = {}
    history, n_eval = raw_batches(path)
    with h5py.File(path, "r", locking=False) as f:
        for name in f["chains"]:
            g = f["chains"][name]
            h = history[int(g.attrs["chain_id"])]
            best = json.loads(g["best"].attrs["scalars"]) if "best" in g else {}
            out[int(g.attrs["chain_id"])] = {
                "budget": int(g.attrs["budget"]),
                "done": bool(g.attrs["done"]),
                "steps": len(h["step"]),
                "objective0": float(h["objective"][0]),
                "statuses": Counter(s.decode() for s in h["status"]),
                "accepted": int(np.count_nonzero(h["accepted"])),
                "best": best,
                "terms": json.loads(g["best/terms"].attrs["scalars"]) if "best" in g else {},
                "active_last": int(np.count_nonzero(g["detail/contact_active"][-1])) if "detail" in g else None,
            }
        meta = json.loads(f.attrs["meta_json"])
    assert meta["n_evaluations"] == n_eval
    return out, n_eval, meta


# -- the numbers ----------------------------------------------------------------
@pytest.mark.parametrize("which", ["synthetic_store", "solver_store"])
def test_json_lists_every_chain_with_the_numbers_in_the_store(which, request, capsys):
    store = request.getfixturevalue(which)
    raw, n_eval, meta = raw_chains(store)
    s = run_json(capsys, store, "--json")
    assert [c["id"] for c in s["chains"]] == sorted(raw)
    assert s["evaluations"] == n_eval and s["status"] == meta["status"] == "complete"
    assert s["state"] == "complete" and s["finished"] and not s["interrupted"]
    assert s["campaign_seed"] == meta["campaign_seed"] and s["physics_sha256"] == meta["physics_sha256"]
    for c in s["chains"]:
        r = raw[c["id"]]
        assert (c["steps"], c["budget"], c["done"]) == (r["steps"], r["budget"], r["done"])
        assert c["best_objective"] == r["best"]["objective"] and c["best_step"] == r["best"]["step"]
        assert c["load"] == r["best"]["load"] and c["terms"] == r["terms"]
        assert c["initial_objective"] == (r["objective0"] if math.isfinite(r["objective0"]) else None)
        assert c["status_counts"] == dict(r["statuses"]) and c["accepted"] == r["accepted"]
        assert c["failures"] == sum(v for k, v in r["statuses"].items() if k != "converged")
        assert c["seed"] == meta["campaign_seed"]
        if r["active_last"] is not None and which == "solver_store":
            assert c["n_active_discs"] == r["active_last"]
    assert s["best_chain"] == min(s["chains"], key=lambda c: c["best_objective"])["id"]


def test_volume_fraction_agrees_with_the_objectives_volume_term(solver_store, capsys):
    s = run_json(capsys, solver_store, "--json")
    for c in s["chains"]:
        # lambda_v * max(0, V - V*) with the paper's weights (15, 0.30)
        assert c["terms"]["volume"] == pytest.approx(15.0 * max(0.0, c["volume_fraction"] - 0.30), rel=1e-12)
        assert 0.3 < c["volume_fraction"] <= 1.0


def test_json_says_where_the_evaluation_time_went(synthetic_store, capsys):
    """Shares of the summed evaluation time by status, from the journal's rows read by hand;
    failed analyses are every status but converged and infeasible (here the synthetic faults)."""
    status, start, end = raw_evaluations(synthetic_store)
    history, _ = raw_batches(synthetic_store)
    s = run_json(capsys, synthetic_store, "--json")
    spent = end - start
    assert s["evaluation_time_s"] == pytest.approx(spent.sum(), rel=1e-12)
    shares = {k: spent[status == k].sum() / spent.sum() for k in set(status)}
    assert s["time_share_by_status"] == pytest.approx(shares, rel=1e-9)
    failed = sum(v for k, v in shares.items() if k not in ("converged", "infeasible"))
    assert failed > 0.0 and s["failed_time_share"] == pytest.approx(failed, rel=1e-9)
    consumed = [v.decode() for h in history.values() for v in h["status"]]
    assert s["infeasible_step_share"] == pytest.approx(consumed.count("infeasible") / len(consumed))


def test_json_round_trips(synthetic_store, capsys):
    s = run_json(capsys, synthetic_store, "--json")  # strict JSON (no NaN or Infinity)
    assert json.loads(json.dumps(s, allow_nan=False)) == s
    for key in ("id", "scene", "target", "seed", "steps", "budget", "initial_objective", "best_objective",
                "terms", "volume_fraction", "load", "status_counts"):
        assert all(key in c for c in s["chains"]), key


def test_text_report_has_a_row_per_chain_with_its_numbers(synthetic_store, capsys):
    s = run_json(capsys, synthetic_store, "--json")
    assert cli_report.main([synthetic_store]) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line.startswith("│") and line.count("│") > 10]  # chain table
    assert "syn: complete" in text and f"{s['evaluations']} evaluations" in text
    for c in s["chains"]:
        row = [r for r in rows if r.split("│")[1].strip() == str(c["id"])]
        assert len(row) == 1, c["id"]
        assert f"{c['best_objective']:.6g}" in row[0] and f"{c['steps']}/{c['budget']}" in row[0]
    assert "rejected steps by status" in text and "error" in text


def raw_chain_group(path, chain_id):
    """(best scalars, best path, detail/contact_active) of one chain, read with h5py."""
    with h5py.File(path, "r", locking=False) as f:
        (g,) = [f["chains"][n] for n in f["chains"] if int(f["chains"][n].attrs["chain_id"]) == chain_id]
        return json.loads(g["best"].attrs["scalars"]), g["best/path"][()], g["detail/contact_active"][()]


def test_chain_details_text_and_json(solver_store, capsys):
    d = run_json(capsys, solver_store, "--chain", "1", "--json")
    best, path, active = raw_chain_group(solver_store, 1)
    assert d["id"] == 1 and d["best_objective"] == best["objective"]
    assert sum(d["terms_share"].values()) == pytest.approx(1.0)
    assert [e["disc"] for e in d["contact_events"]] == sorted(int(k) for k in np.flatnonzero(active.any(axis=0)))
    assert d["path"]["points"] == len(path)
    assert cli_report.main([solver_store, "--chain", "1"]) == 0
    text = capsys.readouterr().out
    assert "best objective by term" in text and "volume fraction" in text
    assert cli_report.main([solver_store, "--chain", "7"]) == 2
    assert "no chain 7" in capsys.readouterr().err


def _digest_of_edited_copy(store, tmp_path, capsys, edit):
    """``report --digest`` of a copy of ``store`` after ``edit(head, batches)``: the head and each
    journal batch as h5py files open for writing (docs/store.md), reframed afterwards."""
    import io
    import shutil
    import struct
    import zlib

    copy = str(tmp_path / f"edited{len(os.listdir(tmp_path))}.h5")
    shutil.copy(store, copy)
    with h5py.File(store, "r", locking=False) as head, open(store + ".journal", "rb") as fh:
        prefix = fh.read(40)
        images = []
        while fh.tell() < head.attrs["journal_bytes"]:
            _, n, _ = struct.unpack("<8sQI", fh.read(20))
            images.append(io.BytesIO(fh.read(n)))
    batches = [h5py.File(image, "r+") for image in images]
    with h5py.File(copy, "r+", locking=False) as f:
        edit(f, batches)
        for batch in batches:
            batch.close()
        with open(copy + ".journal", "wb") as out:
            out.write(prefix)
            for image in images:
                payload = image.getvalue()
                out.write(struct.pack("<8sQI", b"CCMBATCH", len(payload), zlib.crc32(payload)) + payload)
            f.attrs["journal_bytes"] = out.tell()
    capsys.readouterr()
    assert cli_report.main([copy, "--digest"]) == 0
    return capsys.readouterr().out.strip()


def _nudge(dataset, index=0):
    """Move one float of a dataset to the next representable number."""
    values = dataset[()]
    values.flat[index] = np.nextafter(values.flat[index], np.inf)
    dataset[...] = values


def test_digest_covers_the_deterministic_content_only(synthetic_store, tmp_path, capsys):
    """Timing fields change nothing; one ulp of any result changes the digest."""
    reference = _digest_of_edited_copy(synthetic_store, tmp_path, capsys, lambda f, batches: None)
    assert len(reference) == 64 and set(reference) <= set("0123456789abcdef")
    chain = "chains/00000"

    def timing(f, batches):
        for b in batches:
            b["history/wall_time"][...] = 1234.5
            for column in ("t_submit", "t_start", "t_end"):
                b[f"evaluations/{column}"][...] = 0.0
            b["evaluations/worker"][...] = 7
            b["evaluations/eval_id"][...] = b["evaluations/eval_id"][()][::-1]
        f.attrs["meta_json"] = json.dumps({**json.loads(f.attrs["meta_json"]), "elapsed_s": 1.0})

    assert _digest_of_edited_copy(synthetic_store, tmp_path, capsys, timing) == reference

    def first(batches, name):
        """The first batch with a row in table ``name``."""
        return next(b for b in batches if len(b[name]))

    def consumed(batches):
        b = first(batches, "evaluations/eval_id")
        used = int(np.flatnonzero(b["evaluations/used"][()] & np.isfinite(b["evaluations/objective"][()]))[0])
        _nudge(b["evaluations/objective"], used)

    for what, edit in enumerate((
        lambda f, batches: _nudge(first(batches, "history/step")["history/objective"], 1),
        lambda f, batches: _nudge(f[f"{chain}/best/path"], 3),
        lambda f, batches: _nudge(first(batches, "accepted/step")["accepted/masks"], 2),
        lambda f, batches: consumed(batches),
        lambda f, batches: first(batches, "history/step")["history/status"].__setitem__(0, b"timeout"),
    )):
        assert _digest_of_edited_copy(synthetic_store, tmp_path, capsys, edit) != reference, what


# -- interrupted and live stores ------------------------------------------------------
def test_report_of_a_sigterm_interrupted_store_says_so(tmp_path, capsys):
    cfg, out = write_synthetic(tmp_path, steps=400, cost=0.01)
    proc = subprocess.Popen([*CAMPAIGN, cfg, "--serial"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: steps_in(out) >= 5)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3
    s = run_json(capsys, out, "--json")
    assert s["status"] == "interrupted" and s["state"] == "interrupted" and s["interrupted"]
    assert not s["finished"] and s["chains_done"] < s["n_chains"] and "SIGTERM" in s["message"]
    assert cli_report.main([out]) == 0
    text = " ".join(capsys.readouterr().out.split())  # long paths wrap
    assert "INTERRUPTED" in text and "not finished" in text and f"--output {out} --resume" in text


def test_a_running_store_whose_writer_is_gone_is_reported_interrupted(synthetic_store, tmp_path, capsys):
    state = HDF5Store(synthetic_store).read()
    state.meta["status"] = "running"
    store = str(tmp_path / "killed.h5")
    HDF5Store(store).write(state)
    s = run_json(capsys, store, "--json")  # no lock: the writer is gone (kill -9)
    assert s["state"] == "interrupted" and "without a final checkpoint" in s["state_note"]
    with open(store + ".lock", "w") as fh:  # a live writer: this test process
        json.dump({"host": __import__("socket").gethostname(), "pid": os.getpid(), "started": 0}, fh)
    s = run_json(capsys, store, "--json")
    assert s["state"] == "running" and s["writer"]["alive"] is True


def test_follow_refreshes_until_complete_without_disturbing_the_writer(tmp_path, capsys):
    cfg, out = write_synthetic(tmp_path, name="live", steps=30, cost=0.01)
    reference = str(tmp_path / "reference.h5")
    assert cli_run.main([cfg, "--serial", "--output", reference]) == 0
    proc = subprocess.Popen([*CAMPAIGN, cfg, "--serial"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        capsys.readouterr()
        assert cli_report.main([out, "--follow", "--json", "--interval", "0.05"]) == 0
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(lines) >= 2 and lines[-1]["status"] == "complete"
    assert [x["steps"] for x in lines] == sorted(x["steps"] for x in lines)
    from campaign.service.digest import digest

    assert digest(HDF5Store(out).read()) == digest(HDF5Store(reference).read())


def test_bad_options_exit_2(synthetic_store, tmp_path, capsys):
    assert cli_report.main([str(tmp_path / "none.h5")]) == 2
    assert cli_report.main([synthetic_store, "--follow", "--digest"]) == 2
    assert cli_report.main([synthetic_store, "--snapshot", "x.jpg"]) == 2
    assert cli_report.main([synthetic_store, "--snapshot", "x.png", "--json"]) == 2
    assert cli_report.main([synthetic_store, "--term", "nope"]) == 2
    assert cli_report.main([synthetic_store, "--interval", "0"]) == 2
    assert cli_report.main([synthetic_store, "--json", "--digest"]) == 2


# -- figures --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def contact_view(solver_store):
    state = HDF5Store(solver_store).read()
    views = [report.best_view(state, r.chain_id) for r in state.chains]
    views = [v for v in views if v.active.any()]
    assert views, "the strip campaign should press the strip onto the scene disc"
    return state, views[0]


def _mm_equal(ax):
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"
    assert ax.get_aspect() == 1.0


def test_design_figure_axes_mesh_and_discs(contact_view):
    _, view = contact_view
    fig = report_figures.design_figure(view)
    try:
        assert len(fig.axes) == 2
        for i, ax in enumerate(fig.axes):
            _mm_equal(ax)
            meshes = [c for c in ax.collections if c.get_gid() == "mesh"]
            assert len(meshes) == 1 and len(meshes[0].get_paths()) == len(view.cells)
            discs = [p for p in ax.patches if p.get_gid() in ("obstacle", "disc", "active")]
            assert len(discs) == len(view.discs)
            active = view.active[0 if i == 0 else -1]
            assert sum(p.get_gid() == "active" for p in discs) == int(np.count_nonzero(active))
        assert sum(p.get_gid() == "active" for p in fig.axes[1].patches) >= 1
        assert [c.get_gid() for c in fig.axes[1].collections].count("outline") == 1
        deformed = fig.axes[1].collections[1].get_paths()[0].vertices[:6]
        scale = report_figures.magnification(view)
        np.testing.assert_allclose(deformed, (view.nodes + scale * view.displacements[-1])[view.cells[0]])
    finally:
        report_figures.plt.close(fig)


def test_path_figure_target_path_and_kinks(contact_view):
    _, view = contact_view
    fig = report_figures.path_figure(view)
    try:
        (ax,) = fig.axes
        _mm_equal(ax)
        lines = {line.get_label(): line for line in ax.get_lines()}
        target = next(v for k, v in lines.items() if k.startswith("target ("))
        traced = next(v for k, v in lines.items() if k.startswith("traced path"))
        np.testing.assert_allclose(np.column_stack(target.get_data()), view.target)
        np.testing.assert_allclose(np.column_stack(traced.get_data()), view.path)
        np.testing.assert_allclose(view.target[0], view.path[0])  # placed at the undeformed port
        assert len(lines["target kink"].get_xdata()) == len(view.target_kinks) == 1  # kink1_mid_45
        onsets = [line for line in ax.get_lines() if line.get_marker() == "D"]
        assert len(onsets) == len(view.contact_events) >= 1
    finally:
        report_figures.plt.close(fig)


def test_stages_figure_has_three_or_more_intermediate_configurations(contact_view):
    _, view = contact_view
    levels = report.stage_levels(view)
    fig = report_figures.stages_figure(view)
    try:
        assert len(fig.axes) == len(levels) >= 4 and levels[-1] == len(view.load_factors) - 1
        assert sum(0 < view.load_factors[k] < 1 for k in levels) >= 3
        for ax, k in zip(fig.axes, levels):
            _mm_equal(ax)
            assert f"level {k}" in ax.get_title()
            assert sum(p.get_gid() == "active" for p in ax.patches) == int(np.count_nonzero(view.active[k]))
        assert {e["level"] for e in view.contact_events} <= set(levels)
    finally:
        report_figures.plt.close(fig)


def test_campaign_figures_lines_and_bars(synthetic_store):
    state = HDF5Store(synthetic_store).read()
    fig = report_figures.convergence_figure(state)
    try:
        (ax,) = fig.axes
        assert ax.get_xlabel() == "step" and "objective" in ax.get_ylabel()
        assert len(ax.get_lines()) == 2 * len(state.chains) + 2
        history, _ = raw_batches(synthetic_store)
        first = history[min(history)]
        best, steps = np.array(first["best_objective"]), np.array(first["step"])
        statuses = Counter(v.decode() for h in history.values() for v in h["status"])
        drawn = ax.get_lines()[1]
        np.testing.assert_array_equal(drawn.get_xdata(), steps)
        np.testing.assert_array_equal(drawn.get_ydata(), np.where(np.isfinite(best), best, np.nan))
    finally:
        report_figures.plt.close(fig)
    fig = report_figures.term_figure(state, "shape")
    try:
        assert len(fig.axes[0].get_lines()) == len(state.chains) and "shape" in fig.axes[0].get_ylabel()
    finally:
        report_figures.plt.close(fig)
    fig = report_figures.status_figure(state)
    try:
        bars = fig.axes[0].patches
        assert sorted(round(b.get_width()) for b in bars) == sorted(statuses.values())
        assert len(statuses) >= 2  # the synthetic faults give more than one status
    finally:
        report_figures.plt.close(fig)


def test_figures_and_html_are_written(solver_store, tmp_path, capsys):
    out = tmp_path / "fig"
    assert cli_report.main([solver_store, "--figures", str(out)]) == 0
    names = sorted(os.listdir(out))
    state = HDF5Store(solver_store).read()
    expected = {"convergence.png", "status.png", f"term-{report.dominant_term(state)}.png", "report.html"}
    for r in state.chains:
        expected |= {f"chain{r.chain_id:03d}-{k}.png" for k in ("design", "path", "stages")}
    assert set(names) == expected
    for name in names:
        data = (out / name).read_bytes()
        assert len(data) > 1000
        if name.endswith(".png"):
            assert data[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(names) - 1
    assert "http://" not in page.replace('xmlns="http://www.w3.org', "") and "https://" not in page
    for r in state.chains:
        assert f'id="chain-{r.chain_id}"' in page and f"{r.best['objective']:.6g}" in page


def test_snapshot_png_and_svg(synthetic_store, tmp_path, capsys):
    for ext in ("png", "svg"):
        path = tmp_path / f"report.{ext}"
        assert cli_report.main([synthetic_store, "--snapshot", str(path)]) == 0
        assert path.stat().st_size > 1000
    assert (tmp_path / "report.png").read_bytes()[:4] == b"\x89PNG"


def _record(chain_id, best_step, best_objective, migrations=(), epoch=None):
    """A stored chain as the lineage reads it: best step, per-step best objective, migrations, epochs."""
    from types import SimpleNamespace

    steps = len(best_objective)
    return SimpleNamespace(
        chain_id=chain_id, best={"step": best_step}, history_offset=0,
        history={"best_objective": np.asarray(best_objective, dtype=float),
                 "epoch": np.zeros(steps, dtype=np.int64) if epoch is None else np.asarray(epoch)},
        state={"migrations": np.asarray(migrations, dtype=np.int64).reshape(-1, 2)},
    )


def test_a_best_found_after_a_migration_belongs_to_the_donors_family():
    from campaign.report.summary import best_lineages

    # chain 0 finds 5.0 at step 3 and keeps it; chain 1 adopts chain 0's best at checkpoint 6
    # and improves on it at step 8; chain 2 adopts chain 1's best at 10 and improves at 11;
    # chain 3 adopted chain 0 at 6 too, but its best (step 4) is from before.
    c0 = _record(0, 3, [9.0, 8.0, 8.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    c1 = _record(1, 8, [9.5, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 4.0, 4.0, 4.0, 4.0], migrations=[[6, 0]])
    c2 = _record(2, 11, [9.9] * 11 + [3.0], migrations=[[10, 1]])
    c3 = _record(3, 4, [9.0, 9.0, 9.0, 9.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0], migrations=[[6, 0]])
    hops = best_lineages([c0, c1, c2, c3])
    assert hops[0] == [{"chain": 0, "step": 3}]
    assert hops[1] == [{"chain": 1, "step": 8}, {"chain": 0, "step": 3}]
    assert hops[2] == [{"chain": 2, "step": 11}, {"chain": 1, "step": 8}, {"chain": 0, "step": 3}]
    assert hops[3] == [{"chain": 3, "step": 4}]


def test_a_restart_after_a_migration_starts_a_family_of_its_own():
    from campaign.report.summary import best_lineages

    c0 = _record(0, 1, [9.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    c1 = _record(1, 6, [9.5, 9.5, 9.5, 9.5, 9.5, 9.5, 2.0, 2.0], migrations=[[3, 0]], epoch=[0, 0, 0, 0, 1, 1, 1, 1])
    assert best_lineages([c0, c1])[1] == [{"chain": 1, "step": 6}]


def test_the_report_counts_the_families_of_the_best_designs():
    from campaign.report.summary import family_counts

    meets = {"hausdorff": True, "kink_turn": True}
    chains = [{"id": i, "family": f, "path_error": {"meets": {**meets, "kink_turn": ok}}}
              for i, (f, ok) in enumerate([(0, False), (0, False), (5, True), (5, True), (5, True), (4, True)])]
    assert family_counts(chains) == {"designs": 6, "families": 3, "meeting": 4, "meeting_families": 2}


def test_report_shows_the_versions_a_store_was_made_with(synthetic_store, capsys):
    """The store's versions are printed; a version that differs from this install is named."""
    from rich.console import Console

    from campaign.report.summary import campaign_summary
    from campaign.service.store import HDF5Store, package_versions

    s = run_json(capsys, synthetic_store, "--json")
    assert s["versions"]["numpy"] == np.__version__ and s["version_changes"] == []
    state = HDF5Store(synthetic_store).read()
    state.meta["versions"] = {**package_versions(), "numpy": "1.0.0"}
    s = campaign_summary(state)
    assert s["version_changes"] == [f"numpy: 1.0.0 -> {np.__version__}"]
    console = Console(width=200, record=True, file=io.StringIO())
    console.print(cli_report.summary_renderable(s))
    text = console.export_text()
    assert "made with ccm-campaign" in text and "numpy 1.0.0" in text
    assert f"this install differs (numpy: 1.0.0 -> {np.__version__})" in text
