"""``ccm-campaign report STORE``: what a campaign store holds.

Without options: a campaign summary (config, ranks, evaluations, wall time,
throughput, status counts, whether it is finished or interrupted) and one row
per chain. ``--chain ID`` details one chain; ``--json`` prints the same as
JSON; ``--digest`` the hash of everything deterministic (equal for serial,
MPI, pool and interrupted-then-resumed runs of the same campaign);
``--figures DIR`` writes PNG figures and a self-contained ``report.html``;
``--follow`` refreshes while a campaign writes the store.

Reading never disturbs a running campaign: the writer only ever replaces the
store's head whole (atomic rename) and appends to its journal past the
committed length the head names, and every read opens the published head
read-only, without HDF5 file locks, reads the journal up to that length and
closes both again.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from campaign.cli.args import parse
from campaign.service.evaluator import OK
from campaign.report.fabrication import fabrication_text, pieces_text, verdict_text
from campaign.report.summary import (FINAL_STATUSES, TERMS, campaign_summary, chain_details, clock_verdicts_text,
                                     evaluation_time_text, jsonable, time_to_text, versions_text)

#: Seconds between refreshes of ``--follow``.
FOLLOW_INTERVAL_S = 2.0


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign report", description="Summarise a campaign store.")
    p.add_argument("store", help="campaign store (.h5)")
    p.add_argument("--chain", type=int, metavar="ID", help="details of one chain")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--digest", action="store_true", help="print the deterministic digest only")
    out.add_argument("--json", action="store_true", help="print the summary (or the chain) as JSON")
    p.add_argument("--figures", metavar="DIR", help="write PNG figures and report.html into DIR")
    p.add_argument("--term", help=f"objective term to plot against step: {', '.join(TERMS)} (default: the largest)")
    p.add_argument("--follow", action="store_true", help="refresh while a campaign writes the store")
    p.add_argument("--interval", type=float, default=FOLLOW_INTERVAL_S, metavar="S",
                   help=f"seconds between --follow refreshes (default {FOLLOW_INTERVAL_S:g})")
    p.add_argument("--snapshot", metavar="FILE",
                   help="also save the terminal report as a picture: .png, .svg, .html or .txt")
    p.add_argument("--min-feature", type=float, metavar="MM",
                   help="process minimum (mm): best designs with a thinner member, a narrower gap or a disc "
                        "clearance below it are reported as failing the fabrication check")
    return p


def main(argv=None):
    """Entry point; returns the exit code (2 if the store cannot be read or the options clash)."""
    parser = build_parser()
    args, code = parse(parser, argv)
    if args is None:
        return code
    problem = _option_problem(args)
    if problem:
        print(f"ccm-campaign report: {problem}", file=sys.stderr)
        return 2
    if args.follow:
        return follow(args)
    state = _read(args.store)
    if state is None:
        return 2
    return show(state, args)


def _option_problem(args):
    if args.follow and (args.digest or args.figures or args.snapshot):
        return "--follow shows the summary (or --json lines); it cannot be combined with --digest, --figures or --snapshot"
    if args.snapshot and (args.json or args.digest):
        return "--snapshot saves the terminal report; it cannot be combined with --json or --digest"
    if not (args.interval > 0 and math.isfinite(args.interval)):
        return "--interval: must be a positive number of seconds"
    if args.min_feature is not None and not (args.min_feature > 0 and math.isfinite(args.min_feature)):
        return "--min-feature: must be a positive number of mm"
    if args.snapshot and os.path.splitext(args.snapshot)[1].lower() not in (".png", ".svg", ".html", ".txt"):
        return "--snapshot: the file must end in .png, .svg, .html or .txt"
    return ""


def _read(path):
    """The store's state, or None after a one-line message."""
    from campaign.service.store import HDF5Store, StoreError

    store = HDF5Store(path)
    if not store.exists():
        print(f"ccm-campaign: {path}: no such store", file=sys.stderr)
        return None
    try:
        return store.read()
    except StoreError as err:
        print(f"ccm-campaign: {err}", file=sys.stderr)
        return None


def show(state, args):
    """Print what ``args`` ask for about ``state``; write figures; return the exit code."""
    if args.digest:
        from campaign.service.digest import digest

        print(digest(state))
        if not state.meta.get("reproducible", True):
            print("ccm-campaign report: warning: this store is not reproducible: a clock decided at least "
                  f"one outcome ({clock_verdicts_text(state.meta)}), so another run may give another digest",
                  file=sys.stderr)
        return 0
    try:
        data = chain_details(state, args.chain, args.store, args.min_feature) if args.chain is not None else None
    except KeyError as err:
        print(f"ccm-campaign report: --chain: {err.args[0]}", file=sys.stderr)
        return 2
    if args.term is not None:
        from campaign.report.summary import term_names

        if args.term not in term_names(state):
            print(f"ccm-campaign report: --term: {args.term!r} is not a term of this store "
                  f"({', '.join(term_names(state))})", file=sys.stderr)
            return 2
    s = summary(state, args.store, args.min_feature)
    if args.json:
        print(json.dumps(jsonable(data if data is not None else s), indent=2))
    else:
        renderable = (chain_renderable(s, data, args.store) if data is not None
                      else summary_renderable(s, args.store))
        console = _console()
        console.print(renderable)
        if args.snapshot:
            save_snapshot(renderable, args.snapshot)
            print(f"terminal report saved to {args.snapshot}")
    if args.figures:
        files = write_report_files(state, s, args.figures, args.chain, args.term, args.store, args.min_feature)
        print(f"{len(files) - 1} figures and {files[-1]} written", file=sys.stderr if args.json else sys.stdout)
    return 0


def summary(state, store_path=None, min_feature=None):
    """Campaign and per-chain figures as plain data (see :func:`campaign.report.summary.campaign_summary`)."""
    return campaign_summary(state, store_path, min_feature)


def write_report_files(state, s, directory, chain_id=None, term=None, store_path="", min_feature=None):
    """Figures and ``report.html`` into ``directory``; returns the paths written (html last)."""
    from campaign.report.figures import write_figures
    from campaign.report.html import write_html

    chains = None if chain_id is None else [chain_id]
    figures = write_figures(state, directory, chains, term)
    details = [chain_details(state, c["id"], store_path, min_feature) for c in s["chains"]
               if chains is None or c["id"] in chains]
    html = write_html(os.path.join(directory, "report.html"), s, details, figures, store_path)
    return [f.path for f in figures] + [html]


# -- --follow ---------------------------------------------------------------------
def follow(args, sleep=time.sleep, clock=time.monotonic):
    """Re-read the store whenever the writer publishes a new snapshot, until the campaign stops.

    Each refresh stats the path and, if a new head was renamed into place,
    reads it and the journal rows it commits: the writer never waits for this
    reader and this reader never sees a half-written row. Stops when
    the store reaches a final status, when its writer is gone, or on Ctrl-C.
    """
    from campaign.service.store import HDF5Store, StoreError

    console = _console()
    live = _live(console) if console.is_terminal and not args.json else None
    seen, waiting_said = None, False
    try:
        while True:
            signature = _signature(args.store)
            if signature is None and not waiting_said:
                print(f"waiting for {args.store} to be written ...", file=sys.stderr)
                waiting_said = True
            if signature is not None and signature != seen:
                try:
                    state = HDF5Store(args.store).read()
                except StoreError:
                    state = None  # not a published store (yet); look again next time
                if state is not None:
                    seen = signature
                    s = summary(state, args.store, args.min_feature)
                    # A "running" store whose writer is gone may just have been replaced by the
                    # writer's final snapshot after we opened it: look again before concluding.
                    if s["status"] == "running" and s["state"] == "interrupted" and _signature(args.store) != seen:
                        continue
                    _refresh(console, live, state, s, args)
                    if s["status"] in FINAL_STATUSES or s["state"] == "interrupted":
                        return 0
            sleep(args.interval)
    except KeyboardInterrupt:
        return 0
    finally:
        if live is not None:
            live.stop()


def _signature(path):
    """(inode, size, mtime) of the published file: changes with every atomic replace."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _live(console):
    from rich.live import Live

    live = Live(console=console, auto_refresh=False, redirect_stdout=False)
    live.start()
    return live


def _refresh(console, live, state, s, args):
    if args.json:
        data = chain_details(state, args.chain, args.store, args.min_feature) if args.chain is not None else s
        print(json.dumps(jsonable(data)), flush=True)
        return
    if args.chain is not None:
        renderable = chain_renderable(s, chain_details(state, args.chain, args.store, args.min_feature), args.store)
    else:
        renderable = summary_renderable(s, args.store)
    if live is not None:
        live.update(renderable, refresh=True)
    else:
        console.rule(time.strftime("%H:%M:%S"))
        console.print(renderable)


# -- rendering --------------------------------------------------------------------
def _console(stream=None):
    from rich.console import Console

    stream = stream or sys.stdout
    # rich wraps to 80 columns off a terminal; logs and pipes deserve full rows
    return Console(file=stream, width=None if getattr(stream, "isatty", lambda: False)() else 150)


def print_summary(s, stream=None):
    """The summary as tables (rich; plain text when not on a terminal)."""
    _console(stream).print(summary_renderable(s))


def state_line(s, store_path=None):
    """One line: name, state (interrupted stands out), and what to do about it."""
    colour = {"complete": "green", "running": "cyan", "interrupted": "bold red"}.get(s["state"], "bold yellow")
    line = f"[bold]{s['name']}[/bold]: [{colour}]{s['state'].upper() if s['state'] != 'complete' else 'complete'}[/]"
    line += f" · {s['chains_done']}/{s['n_chains']} chains done · {s['steps']}/{s['budget']} steps"
    if s["message"]:
        line += f" · {_escape(s['message'])}"
    if s["state_note"]:
        line += f"\n  {_escape(s['state_note'])}"
    if s["state"] == "interrupted":
        config = s.get("config_source") or "CONFIG.yaml"
        line += (f"\n  continue it with: [bold]ccm-campaign {_escape(config)} --output "
                 f"{_escape(store_path or 'STORE')} --resume[/bold]")
    return line


def summary_renderable(s, store_path=None):
    """The campaign summary and the chain table as one rich renderable."""
    from rich.console import Group

    run = s["last_run"] or {}
    counts = ", ".join(f"{k} {v}" for k, v in s["status_counts"].items())
    scenes = sorted({c["scene"] for c in s["chains"]})
    scene = f"scene {_escape(scenes[0])} · " if len(scenes) == 1 else ""
    head = [
        state_line(s, store_path),
        f"  {scene}config {_escape(s['config_source'] or '?')} · evaluator {s['evaluator']} · seed {s['campaign_seed']} · "
        f"physics {s['physics_sha256'][:12]}",
        f"  {s['runs']} run(s); last: {run.get('transport', '?')}, {s['ranks']} rank(s), "
        f"{run.get('workers', '?')} worker(s) on {run.get('host', '?')}"
        + ("" if s["reproducible"] else f" · [yellow]not reproducible (a clock decided: "
                                         f"{_escape(clock_verdicts_text(s))})[/]"),
        f"  {s['evaluations']} evaluations ({s['evaluations_consumed']} consumed, {s['evaluations_discarded']} "
        f"discarded speculative or retried, {s['evaluations_detail']} detail) in {_duration(s['wall_time_s'])} = "
        f"{s['evaluations_per_s']:.2f} evaluations/s, of them useful (consumed) "
        f"{s['evaluations_per_s'] * s['evaluations_consumed'] / max(1, s['evaluations']):.2f}/s, useful share "
        f"{s['evaluations_consumed'] / max(1, s['evaluations_consumed'] + s['evaluations_discarded']):.2f}",
        f"  statuses: {counts or '-'}",
        f"  {evaluation_time_text(s)}",
        *([f"  {time_to_text(s['chains'])}"] if time_to_text(s["chains"]) else []),
        f"  made with {_escape(versions_text(s))}",
    ]
    if s["version_changes"]:
        head.append(f"  [yellow]this install differs ({_escape(', '.join(s['version_changes']))}): a re-run or "
                    "re-check may differ at round-off; requirements.lock holds the versions of the documented "
                    "digests[/]")
    parts = [*head, chain_table(s), TABLE_KEY]
    paths = path_error_table(s["chains"])
    if paths is not None:
        parts += ["path error of the best designs (target anchored at the undeformed port):", paths,
                  family_text(s), PATH_KEY]
    verified = verification_table(s["chains"])
    if verified is not None:
        parts += ["the best designs verified against the continuum (what the fabricated part does):", verified,
                  VERIFICATION_KEY]
    fabrication = fabrication_table(s["chains"])
    if fabrication is not None:
        parts += ["fabrication check of the best designs, as analysed:", fabrication, FABRICATION_KEY]
    rejected = rejection_table(s)
    return Group(*parts, *([rejected] if rejected is not None else []))


def chain_table(s):
    """One row per chain: identity, progress, best objective and terms, design, rejections."""
    from rich.table import Table

    several_scenes = len({c["scene"] for c in s["chains"]}) > 1
    table = Table(header_style="bold")
    columns = (("chain", "right"), *((("scene", "left"),) if several_scenes else ()), ("target", "left"),
               ("seed/rep", "right"), ("steps", "right"), ("best", "right"), *((t, "right") for t in _short_terms()),
               ("V", "right"), ("load N", "right"), ("discs", "right"), ("best at", "right"), ("rejected", "right"))
    for name, justify in columns:
        table.add_column(name, justify=justify)
    for c in s["chains"]:
        steps = f"{c['steps']}/{c['budget']}" + (" ✓" if c["done"] else "")
        discs = "-" if c["n_discs"] < 0 else f"{c['n_active_discs']}/{c['n_discs']}"
        rejected = f"{c['failures']}" + (f" ({100 * c['failures'] / c['steps']:.0f} %)" if c["steps"] else "")
        table.add_row(
            str(c["id"]), *((c["scene"],) if several_scenes else ()), c["target"], f"{c['seed']}/{c['replica']}",
            steps if c["done"] else f"[yellow]{steps}[/]", _num(c["best_objective"]),
            *(_num(c["terms"].get(t), 3) for t in TERMS), _num(c["volume_fraction"], 3),
            _num(c["load"], 4), discs, _where(c), rejected,
            style="bold" if c["id"] == s["best_chain"] else None,
        )
    return table


def _table(names, left=()):
    """A rich table with bold headers, the ``left`` columns left-aligned and the others right."""
    from rich.table import Table

    table = Table(header_style="bold")
    for name in names:
        table.add_column(name, justify="left" if name in left else "right")
    return table


def path_error_table(chains):
    """The designer's path error of each chain's best design, and the medians (None if none has one)."""
    rows = [c for c in chains if c.get("path_error")]
    if not rows:
        return None
    names = ("chain", "target", "family", "Hausdorff mm", "H/L", "mean mm", "mean/L", "length ×",
             "direction °", "kink turn ° (target → traced, at contact)", "bar")
    table = _table(names, left=[n for n in names if n in ("target", "bar") or n.startswith("kink")])
    for c in rows:
        e = c["path_error"]
        table.add_row(str(c["id"]), c["target"], str(c.get("family", c["id"])), _num(e["hausdorff"], 3),
                      _num(e["hausdorff_rel"], 2), _num(e["mean"], 3), _num(e["mean_rel"], 2),
                      _num(e["length_ratio"], 3), _num(e["direction_error"], 3), kink_text(e), bar_text(e["meets"]))
    h = sorted(c["path_error"]["hausdorff_rel"] for c in rows)
    median = h[len(h) // 2] if len(h) % 2 else 0.5 * (h[len(h) // 2 - 1] + h[len(h) // 2])
    table.add_row("median", "", "", "", _num(median, 2), "", "", "", "", "", "", style="bold")
    return table


def verification_table(chains):
    """Search and verified path of each chain's best design side by side (None if none is verified)."""
    rows = [c for c in chains if c.get("verification")]
    if not rows:
        return None
    names = ("chain", "target", "verified at", "status", "H/L search", "H/L verified", "gap/L",
             "kink turn ° verified", "contact at (search → verified)", "objective (search → verified)", "bar verified")
    table = _table(names, left=("target", "verified at", "status", "kink turn ° verified", "bar verified"))
    for c in rows:
        v, e = c["verification"], c["verification"]["path_error"]
        search = (c.get("path_error") or {}).get("hausdorff_rel")
        onsets = f"{_num(v['onset'], 3)} → {_num(v['onset_verified'], 3)}"
        status = v["status"] + ("" if v["current"] else " (of an earlier best)")
        table.add_row(str(c["id"]), c["target"], f"subcell {v['subcell']}", status if v["status"] == OK else
                      f"[red]{_escape(status)}[/]", _num(search, 2), _num(e["hausdorff_rel"], 2) if e else "-",
                      _num(v["search_gap_rel"], 2), kink_text(e) if e else "-", onsets,
                      f"{_num(v['objective'], 4)} → {_num(v['objective_verified'], 4)}", bar_text(e["meets"]) if e else "-")
    verified = sorted(c["verification"]["path_error"]["hausdorff_rel"] for c in rows if c["verification"]["path_error"])
    if verified:
        n = len(verified)
        median = verified[n // 2] if n % 2 else 0.5 * (verified[n // 2 - 1] + verified[n // 2])
        table.add_row("median", "", "", "", "", _num(median, 2), "", "", "", "", "", style="bold")
    return table


VERIFICATION_KEY = ("[dim]verified at: the same design analysed with quadratic triangles (fidelity.subcell, "
                    "evaluation.verify_subcell; within 2 % of the converged continuum, docs/accuracy.md); H/L: "
                    "largest distance to the target over its length on the search's and on the verified path; "
                    "gap/L: largest distance between the two paths over the target length; contact at: load "
                    "fraction of the first contact[/dim]")


def family_text(s):
    """How many independent design families the best designs are, and how many of them meet the bar."""
    f = s["families"]
    return (f"  {f['designs']} best designs in {_families(f['families'])} (the chain each one's lineage starts "
            f"from, through the portfolio's migrations); meeting the bar: {f['meeting']} design(s) of "
            f"{_families(f['meeting_families'])}")


def _families(n):
    return f"{n} famil{'y' if n == 1 else 'ies'}"


def kink_text(e):
    """``+45 → +12 (contact)`` per kink of one path error."""
    def one(k):
        at = {True: " (contact)", False: " (no contact)", None: ""}[k["contact_onset"]]
        return f"{k['target_turn']:+.0f} → {_signed(k['traced_turn'])}{at}"
    return "; ".join(one(k) for k in e["kinks"]) or "-"


def bar_text(meets):
    """Which criteria of the synthesis bar a best design meets: H dir L turn legs contact, or ✓ for all."""
    names = (("hausdorff", "H"), ("direction", "dir"), ("length", "L"), ("kink_turn", "turn"),
             ("legs", "legs"), ("kink_at_contact", "contact"))
    if all(meets.get(k, True) for k, _ in names):
        return "✓"
    return "✗ " + " ".join(label for k, label in names if not meets.get(k, True))


def _signed(x):
    return f"{x:+.0f}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"


PATH_KEY = ("[dim]family: the chain whose own start (or restart) the best design descends from, through the "
            "portfolio's migrations; Hausdorff: largest distance between traced and target path; mean: mean distance; "
            "/L: over the target length; length ×: traced / target length; direction: initial direction "
            "error; kink turn: the target's and the traced path's turn across the kink's stretch, and whether a contact "
            "that starts there turns the path; bar: H/L <= 0.30, |direction| <= 30°, length within ±25 %, every kink's "
            "turn within 15° and caused by a contact, every leg's net turn within 15° (docs/synthesis.md §0)[/dim]")


def rejection_table(s):
    """Rejected steps per chain and status (None when nothing was rejected)."""
    from rich.table import Table

    statuses = sorted({k for c in s["chains"] for k in c["status_counts"] if k != OK})
    if not statuses:
        return None
    from rich.console import Group

    table = Table(header_style="bold")
    table.add_column("chain", justify="right")
    for name in statuses:
        table.add_column(name, justify="right")
    for c in s["chains"]:
        table.add_row(str(c["id"]), *(str(c["status_counts"].get(k, 0) or "-") for k in statuses))
    return Group("rejected steps by status:", table)


TABLE_KEY = ("[dim]best: objective of the best design; its terms: a, b shape descriptors, L length, "
             "θ orientation, vol volume, pos position (designer objective); V volume fraction; discs: in contact at full load / all; "
             "best at: step (epoch after restarts); bold: the best chain[/dim]")


def _short_terms():
    return {"shape_a": "a", "shape_b": "b", "length": "L", "orientation": "θ", "volume": "vol",
            "position": "pos", "turning": "turn"}.values()


def _where(c):
    if c["best_step"] < 0:
        return "-"
    return f"{c['best_step']}" + (f" (ep {c['best_epoch']})" if c["best_epoch"] > 0 else "")


def chain_renderable(s, d, store_path=None):
    """Details of one chain: identity, progress, best objective by term, design, contact, failures."""
    from rich.console import Group
    from rich.table import Table

    info = Table.grid(padding=(0, 2))
    info.add_column(style="bold")
    info.add_column()
    steps = f"{d['steps']}/{d['budget']}" + (f" done: {d['stop_reason']}" if d["done"] else " (not finished)")
    rows = [
        ("chain", f"{d['id']}: scene {d['scene']}, target {d['target']}, replica {d['replica']}, "
                  f"seed {d['seed']} (stream keyed by seed, chain, step)"),
        ("steps", steps),
        ("accepted", f"{d['accepted']} ({_num(100 * d['acceptance_rate'], 3)} % of steps), restarts {d['restarts']}"
                     + "".join(f", from chain {m['donor']}'s best at step {m['checkpoint']}"
                               for m in d.get("migrations", []))),
        ("objective", f"initial {_num(d['initial_objective'])} → best {_num(d['best_objective'])} "
                      f"at step {d['best_step']} (epoch {d['best_epoch']}, {_duration(d['best_wall_time_s'])} "
                      f"into the campaign)"),
        ("design", f"{d['n_masks']} masks, {d['n_contact_masks']} holding a disc; volume fraction "
                   f"{_num(d['volume_fraction'], 4)}; input load {_num(d['load'], 6)} N"),
        ("path", _path_text(d)),
        ("lineage", _lineage_text(d.get("lineage"))),
        ("path error", _path_error_text(d.get("path_error"))),
        ("fabrication", fabrication_text(d.get("fabrication"), d.get("dropped_discs", []))),
        ("contact", _contact_text(d)),
        ("self-contact", _self_contact_text(d)),
        ("detail", {"current": "the best design was re-analysed at the end of the chain (mesh, contact)",
                    "stale": "the stored re-analysis is of an earlier best design",
                    "missing": "not re-analysed yet (the chain has not finished)"}[d["detail"]]),
    ]
    for key, value in rows:
        info.add_row(key, value)
    terms = Table()
    for name in ("term", "value", "share"):
        terms.add_column(name, justify="left" if name == "term" else "right")
    for t in TERMS:
        if t in d["terms"]:
            terms.add_row(t, _num(d["terms"][t]), f"{100 * d['terms_share'].get(t, math.nan):.1f} %")
    terms.add_row("total", _num(d["best_objective"]), "100 %", style="bold")
    parts = [state_line(s, store_path), info, "best objective by term:", terms]
    if d["failure_messages"]:
        fails = Table()
        for name in ("status", "steps", "most common message"):
            fails.add_column(name, justify="right" if name == "steps" else "left", overflow="fold")
        for status, f in d["failure_messages"].items():
            fails.add_row(status, str(f["count"]), _escape(f["message"]) or "-")
        parts += ["rejected steps:", fails]
    return Group(*parts)


def _path_text(d):
    p = d["path"]
    if not p["points"]:
        return "-"
    dx, dy = p["end_displacement"]
    return (f"{p['points']} levels, length {_num(p['length'], 4)} mm (target {_num(d['target_length'], 4)} mm), "
            f"output port moves ({dx:+.4g}, {dy:+.4g}) mm")


def _lineage_text(hops):
    """``chain 1's best at step 543 ← chain 0's best at step 387 ← ...`` (the family's root last)."""
    if not hops or hops[0]["step"] < 0:
        return "-"
    text = " ← ".join(f"chain {h['chain']}'s best at step {h['step']}" for h in hops)
    return text + f" (family {hops[-1]['chain']}: its own start)"


def _path_error_text(e):
    if not e:
        return "-"
    return (f"Hausdorff {_num(e['hausdorff'], 3)} mm ({_num(100 * e['hausdorff_rel'], 3)} % of the target "
            f"length), mean {_num(e['mean'], 3)} mm ({_num(100 * e['mean_rel'], 3)} %), length × "
            f"{_num(e['length_ratio'], 3)}, initial direction off by {_num(e['direction_error'], 3)}°; "
            f"kinks: {kink_text(e)}; bar: {bar_text(e['meets'])}")


def fabrication_table(chains):
    """Per best design: pieces and their roles, volume without dead material, feature sizes, verdict."""
    rows = [c for c in chains if c.get("fabrication")]
    if not rows:
        return None
    table = _table(("chain", "pieces", "V", "V carrying", "thinnest mm", "gap mm", "disc clear mm", "left out",
                    "check"), left=("pieces", "check"))
    for c in rows:
        f = c["fabrication"]
        share = f["carrying_area"] / f["area"] if f["area"] > 0 else math.nan
        table.add_row(str(c["id"]), pieces_text(f), _num(c["volume_fraction"], 3),
                      _num(c["volume_fraction"] * share, 3), _num(f["thinnest_member"], 3),
                      _num(f["narrowest_gap"], 3), _num(f["disc_clearance"], 3),
                      str(len(c.get("dropped_discs", []))) or "-", verdict_text(f))
    return table


FABRICATION_KEY = ("[dim]pieces: mechanism holds the input port; touched: the mechanism presses on it; dead: carries "
                   "nothing (export --without-dead leaves it out); unknown: not re-analysed yet. V carrying: "
                   "volume fraction without dead pieces. left out: discs that met the material at rest, "
                   "not analysed and not exported. check: against --min-feature MM[/dim]")


def _contact_text(d):
    if d["detail"] != "current":
        return "-"
    if not d["contact_events"]:
        return f"{d['n_discs']} disc(s), none touches"
    onsets = ", ".join(f"disc {e['disc']} at load {e['load_factor']:.3g}" for e in d["contact_events"])
    return (f"{d['n_active_discs']} of {d['n_discs']} disc(s) in contact at full load; onsets: {onsets}; "
            f"largest penetration {_num(d['max_penetration'], 3)} mm")


def _self_contact_text(d):
    touches, crosses = d.get("touches_itself", math.nan), d.get("crosses_itself", math.nan)
    if d["detail"] != "current" or (isinstance(touches, float) and math.isnan(touches)):
        return "-"
    text = "never touches itself" if touches is None else (
        f"touches itself from load {touches:.3g} (largest penetration {_num(d['self_contact_penetration'], 3)} mm)")
    if crosses is not None:
        text += f"; CROSSES ITSELF from load {crosses:.3g} (members pass through each other)"
    return text


def save_snapshot(renderable, path, width=150):
    """Save what the terminal shows as .png (drawn here), .svg, .html or .txt (rich's exporters)."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".png":
        from campaign.report.figures import save_terminal_png

        return save_terminal_png(renderable, path, width)
    import io

    from rich.console import Console

    console = Console(record=True, width=width, file=io.StringIO(), force_terminal=True)
    console.print(renderable)
    if ext == ".svg":
        console.save_svg(path, title="ccm-campaign report")
    elif ext == ".html":
        console.save_html(path)
    else:
        console.save_text(path)
    return path


def _num(x, digits=6):
    return f"{x:.{digits}g}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def _duration(seconds):
    if not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        return "-"
    if seconds < 120:
        return f"{seconds:.1f} s"
    minutes, sec = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min {sec:02d} s"


def _escape(text):
    from rich.markup import escape

    return escape(str(text))
