"""One self-contained ``report.html``: the report's tables with its figures embedded.

The PNG files are embedded as ``data:`` URIs and the style sheet is inline,
so the page opens from the file system, can be mailed or archived alone,
and needs no network or server.
"""

from __future__ import annotations

import base64
import html
import math
import time

from campaign.report.fabrication import fabrication_text, pieces_text, verdict_text
from campaign.report.summary import TERMS, clock_verdicts_text, evaluation_time_text, versions_text

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 78em;
       color: #1a1a1a; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; vertical-align: top; }
th { background: #f2f2f2; } td.l, th.l { text-align: left; }
tr.best td { font-weight: bold; }
.state-complete { color: #006d4f; } .state-interrupted, .state-aborted, .state-circuit_breaker { color: #b33c00; }
.state-running { color: #005b8f; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #444; }
.grid { display: flex; flex-wrap: wrap; gap: 1em; } .grid figure { flex: 1 1 30em; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def write_html(path, summary, details, figures, store_path=""):
    """Write ``report.html``.

    Parameters
    ----------
    path : str
    summary : dict
        :func:`campaign.report.summary.campaign_summary`.
    details : list of dict
        :func:`campaign.report.summary.chain_details` of the chains to show.
    figures : list of FigureFile
        Written figures (embedded).
    store_path : str

    Returns
    -------
    str
        ``path``.
    """
    by_chain = {}
    for f in figures:
        by_chain.setdefault(f.chain_id, []).append(f)
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(summary['name'])}: campaign report</title>", f"<style>{STYLE}</style></head><body>",
        f"<h1>{_e(summary['name'])}: campaign report</h1>",
        _campaign_table(summary, store_path),
        "<h2>Chains</h2>", chains_table(summary),
        "<h2>Path error of the best designs</h2>", path_error_table(summary), _families_text(summary),
        "<h2>The best designs verified against the continuum</h2>", verification_table(summary),
        "<h2>Fabrication check of the best designs, as analysed</h2>", fabrication_table(summary),
        '<div class="grid">', *(_figure(f) for f in by_chain.get(None, [])), "</div>",
    ]
    for d in details:
        parts += [f'<h2 id="chain-{d["id"]}">Chain {d["id"]}: {_e(d["target"])}, replica {d["replica"]}</h2>',
                  _chain_table(d), '<div class="grid">', *(_figure(f) for f in by_chain.get(d["id"], [])), "</div>"]
    parts += [f"<p><small>Written {time.strftime('%Y-%m-%d %H:%M:%S')} by <code>ccm-campaign report</code> "
              "from the store alone; nothing was re-run.</small></p>", "</body></html>"]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(parts) + "\n")
    return path


def _campaign_table(s, store_path):
    run = s["last_run"] or {}
    counts = ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()) or "-"
    rows = [
        ("store", store_path or "-"),
        ("state", f'<span class="state-{_e(s["state"])}">{_e(s["state"])}</span>'
                  + (f" — {_e(s['state_note'])}" if s["state_note"] else "")
                  + (f" ({_e(s['message'])})" if s["message"] else ""), True),
        ("configuration", f"{s['config_source']} (sha256 {s['config_sha256'][:12]})"),
        ("evaluator, seed", f"{s['evaluator']}, {s['campaign_seed']}"),
        ("physics hash", s["physics_sha256"]),
        ("runs", f"{s['runs']}; last: {run.get('transport', '?')}, {s['ranks']} rank(s), "
                 f"{run.get('workers', '?')} worker(s) on {run.get('host', '?')}"),
        ("chains", f"{s['chains_done']} of {s['n_chains']} done, {s['steps']} of {s['budget']} steps"),
        ("evaluations", f"{s['evaluations']} ({s['evaluations_consumed']} consumed, "
                        f"{s['evaluations_discarded']} discarded speculative, {s['evaluations_detail']} detail)"),
        ("wall time", f"{s['wall_time_s']:.1f} s, {s['evaluations_per_s']:.2f} evaluations/s"),
        ("statuses", counts),
        ("evaluation time", evaluation_time_text(s).removeprefix("evaluation time ")),
        ("reproducible", "yes" if s["reproducible"] else f"no (a clock decided: {clock_verdicts_text(s)})"),
        ("made with", versions_text(s)
         + (f" — this install differs: {', '.join(s['version_changes'])}" if s["version_changes"] else "")),
    ]
    body = "".join(f'<tr><th class="l">{_e(r[0])}</th><td class="l">{r[1] if len(r) > 2 else _e(r[1])}</td></tr>'
                   for r in rows)
    return f"<table>{body}</table>"


def chains_table(s):
    """The chain table of the terminal report as HTML."""
    head = ["chain", "scene", "target", "seed", "replica", "steps", "initial", "best", *TERMS,
            "volume fraction", "load (N)", "discs in contact", "best at step", "failures"]
    left = {"scene", "target", "failures"}
    rows = ["<tr>" + "".join(f'<th class="{"l" if h in left else ""}">{_e(h)}</th>' for h in head) + "</tr>"]
    for c in s["chains"]:
        fails = ", ".join(f"{k} {v}" for k, v in c["status_counts"].items() if k != "converged") or "-"
        discs = "-" if c["n_discs"] < 0 else f"{c['n_active_discs']} / {c['n_discs']}"
        cells = [f'<a href="#chain-{c["id"]}">{c["id"]}</a>', _e(c["scene"]), _e(c["target"]), c["seed"],
                 c["replica"], f"{c['steps']} / {c['budget']}" + (" ✓" if c["done"] else ""),
                 _n(c["initial_objective"]), _n(c["best_objective"]), *(_n(c["terms"].get(t)) for t in TERMS),
                 _n(c["volume_fraction"], 4), _n(c["load"]), discs, c["best_step"], _e(fails)]
        css = ' class="best"' if c["id"] == s["best_chain"] else ""
        rows.append(f"<tr{css}>" + "".join(
            f'<td class="{"l" if h in left else ""}">{v}</td>' for h, v in zip(head, cells)) + "</tr>")
    return "<table>" + "".join(rows) + "</table>"


def path_error_table(s):
    """The designer's path error of every chain's best design (target anchored at the port)."""
    head = ["chain", "target", "family", "Hausdorff (mm)", "Hausdorff / target length", "mean (mm)",
            "mean / target length", "length ratio", "direction error (°)", "kink turn: target → traced",
            "meets the bar"]
    rows = ["<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for c in s["chains"]:
        e = c.get("path_error")
        if not e:
            continue
        kinks = "; ".join(f"{k['target_turn']:+.0f}° → " + (_n(k["traced_turn"], 3) + "°")
                          + {True: " (contact)", False: " (no contact)", None: ""}[k["contact_onset"]]
                          for k in e["kinks"]) or "-"
        meets = ", ".join(k for k, v in e["meets"].items() if not v and k != "all")
        cells = [c["id"], _e(c["target"]), c.get("family", c["id"]), _n(e["hausdorff"], 3),
                 _n(e["hausdorff_rel"], 2), _n(e["mean"], 3), _n(e["mean_rel"], 2), _n(e["length_ratio"], 3),
                 _n(e["direction_error"], 3), _e(kinks),
                 "yes" if not meets else _e("no: " + meets)]
        rows.append("<tr>" + "".join(f"<td>{v}</td>" for v in cells) + "</tr>")
    return "<table>" + "".join(rows) + "</table>" if len(rows) > 1 else "<p>No best design yet.</p>"


def verification_table(s):
    """Search and verified path of every chain's best design (quadratic triangles, fidelity.subcell)."""
    head = ["chain", "target", "verified at", "status", "Hausdorff / L, search", "Hausdorff / L, verified",
            "search–verified gap / L", "kink turn, verified", "first contact at (search → verified)",
            "objective (search → verified)", "meets the bar, verified"]
    rows = ["<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for c in s["chains"]:
        v = c.get("verification")
        if not v:
            continue
        e = v["path_error"]
        kinks = "; ".join(f"{k['target_turn']:+.0f}° → " + (_n(k["traced_turn"], 3) + "°") for k in e["kinks"]) if e else "-"
        misses = ", ".join(k for k, ok in e["meets"].items() if not ok and k != "all") if e else "-"
        cells = [c["id"], _e(c["target"]), f"subcell {v['subcell']}",
                 _e(v["status"] + ("" if v["current"] else " (of an earlier best)")),
                 _n((c.get("path_error") or {}).get("hausdorff_rel"), 2), _n(e["hausdorff_rel"], 2) if e else "-",
                 _n(v["search_gap_rel"], 2), _e(kinks), f"{_n(v['onset'], 3)} → {_n(v['onset_verified'], 3)}",
                 f"{_n(v['objective'], 4)} → {_n(v['objective_verified'], 4)}",
                 ("yes" if not misses else _e("no: " + misses)) if e else "-"]
        rows.append("<tr>" + "".join(f"<td>{x}</td>" for x in cells) + "</tr>")
    return "<table>" + "".join(rows) + "</table>" if len(rows) > 1 else "<p>No best design verified yet.</p>"


def fabrication_table(s):
    """Pieces, material that carries nothing, feature sizes and the verdict of every best design."""
    head = ["chain", "pieces", "volume fraction", "without dead pieces", "thinnest member (mm)",
            "narrowest gap (mm)", "smallest disc clearance (mm)", "discs left out at rest", "check"]
    rows = ["<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for c in s["chains"]:
        f = c.get("fabrication")
        if not f:
            continue
        share = f["carrying_area"] / f["area"] if f["area"] > 0 else math.nan
        cells = [c["id"], _e(pieces_text(f)), _n(c["volume_fraction"], 3), _n(c["volume_fraction"] * share, 3),
                 _n(f["thinnest_member"], 3), _n(f["narrowest_gap"], 3), _n(f["disc_clearance"], 3),
                 len(c.get("dropped_discs", [])), _e(verdict_text(f, markup=False))]
        rows.append("<tr>" + "".join(f"<td>{v}</td>" for v in cells) + "</tr>")
    return "<table>" + "".join(rows) + "</table>" if len(rows) > 1 else "<p>No best design yet.</p>"


def _families_text(s):
    f = s["families"]
    if not f["designs"]:
        return ""
    return (f"<p>{f['designs']} best designs in {f['families']} design families (a family: the chain whose own "
            f"start the best design descends from, through the portfolio's migrations); {f['meeting']} meet the "
            f"bar, from {f['meeting_families']} famil{'y' if f['meeting_families'] == 1 else 'ies'}.</p>")


def _chain_table(d):
    p = d["path"]
    rows = [
        ("steps", f"{d['steps']} / {d['budget']}" + (f", {d['stop_reason']}" if d["done"] else ", not finished")),
        ("accepted", f"{d['accepted']} ({_n(100 * d['acceptance_rate'], 3)} %), restarts {d['restarts']}"),
        ("objective", f"initial {_n(d['initial_objective'])}, best {_n(d['best_objective'])} at step "
                      f"{d['best_step']} (epoch {d['best_epoch']})"),
        ("terms", ", ".join(f"{t} {_n(d['terms'][t])} ({100 * d['terms_share'].get(t, math.nan):.1f} %)"
                            for t in TERMS if t in d["terms"]) or "-"),
        ("design", f"{d['n_masks']} masks ({d['n_contact_masks']} with a disc), volume fraction "
                   f"{_n(d['volume_fraction'], 4)}, load {_n(d['load'])} N"),
        ("path", "-" if not p["points"] else f"{p['points']} levels, length {_n(p['length'], 4)} mm "
                 f"(target {_n(d['target_length'], 4)} mm)"),
        ("contact", ", ".join(f"disc {e['disc']} from load {e['load_factor']:.3g}" for e in d["contact_events"])
         or ("none" if d["detail"] == "current" else "not re-analysed yet")),
        ("self-contact", _self_contact_cell(d)),
        ("fabrication", fabrication_text(d.get("fabrication"), d.get("dropped_discs", []), markup=False)),
        ("rejections", "; ".join(f"{k} {v['count']} ({v['message'] or '-'})"
                                 for k, v in d["failure_messages"].items()) or "none"),
    ]
    return "<table>" + "".join(f'<tr><th class="l">{_e(k)}</th><td class="l">{_e(v)}</td></tr>'
                               for k, v in rows) + "</table>"


def _figure(f):
    with open(f.path, "rb") as fh:
        data = base64.b64encode(fh.read()).decode("ascii")
    return (f'<figure><img alt="{_e(f.caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(f.name)}: {_e(f.caption)}</figcaption></figure>")


def _n(x, digits=6):
    return f"{x:.{digits}g}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def _e(text):
    return html.escape(str(text))


def _self_contact_cell(d):
    """Whether (and from which load) the best design touches or crosses itself."""
    touches, crosses = d.get("touches_itself", math.nan), d.get("crosses_itself", math.nan)
    if isinstance(touches, float) and math.isnan(touches):
        return "not recorded"
    text = "never touches itself" if touches is None else f"touches itself from load {touches:.3g}"
    return text + ("" if crosses is None else f"; crosses itself from load {crosses:.3g}")
