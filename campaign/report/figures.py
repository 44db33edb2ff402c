"""Figures of a campaign store for ``ccm-campaign report --figures DIR`` (matplotlib, Agg).

Per chain (from its best design, :func:`campaign.report.summary.best_view`):

* ``chainNNN-design.png``: the best design undeformed and deformed at full
  load, every disc drawn, the ones in contact hatched;
* ``chainNNN-path.png``: the target (placed at the undeformed output port)
  against the traced path, the target's kinks and the traced path's contact
  onsets marked;
* ``chainNNN-stages.png``: deformed configurations at about 1/4, 1/2, 3/4 and
  all of the load, and at each contact onset.

For the campaign: ``convergence.png`` (current and best objective against
step, all chains), ``term-<name>.png`` (one objective term of the best design
against step) and ``status.png`` (outcomes of all consumed steps).

Geometry is in mm with equal aspect. Colours are Okabe–Ito
(:mod:`campaign.report.drawing`); contact is also shown by hatching and lines of
different chains also differ by style, so nothing depends on colour alone.
Every function returns the :class:`~matplotlib.figure.Figure` so tests can
inspect its axes; :func:`write_figures` saves and closes them.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from campaign.report import drawing as fx
from campaign.report.drawing import ROLE_COLOURS, plt
from campaign.report.summary import (TERMS, ChainContext, best_view, consumed_status_counts, dominant_term, history_series,
                     stage_levels)
from campaign.search.path_error import target_kinks

#: Resolution of the PNG files (dots per inch).
DPI = 130


@dataclass
class FigureFile:
    """One written figure: ``name`` (file name), ``path``, ``caption``, ``chain_id`` (None: campaign)."""

    name: str
    path: str
    caption: str
    chain_id: int | None = None


# -- per chain ------------------------------------------------------------------
def magnification(view):
    """Displacement scale for drawing: 1, unless the motion would be invisible.

    When the largest displacement is below 1 % of the mechanism's size, a
    round factor that makes it about 10 % is returned (and every title says so).
    """
    if view.displacements.size == 0 or len(view.nodes) == 0:
        return 1.0
    umax = float(np.max(np.hypot(view.displacements[..., 0], view.displacements[..., 1])))
    size = float(np.max(np.ptp(view.nodes, axis=0)))
    if umax <= 0 or umax >= 0.01 * size:
        return 1.0
    raw = 0.1 * size / umax
    exponent = 10.0 ** math.floor(math.log10(raw))
    return float(max(m for m in (1, 2, 5) if m * exponent <= raw) * exponent)


def _scale_note(scale):
    return "" if scale == 1.0 else f" (displacements ×{scale:g})"


def _limits(point_sets, discs=np.zeros((0, 3)), margin=0.04):
    """Common (xlim, ylim) of several point sets and discs, with a relative margin."""
    pts = [np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets if len(p)]
    d = np.asarray(discs, dtype=float).reshape(-1, 3)
    if len(d):
        pts += [d[:, :2] - d[:, 2:3], d[:, :2] + d[:, 2:3]]
    allp = np.vstack(pts) if pts else np.zeros((1, 2))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = margin * max(float(np.max(hi - lo)), 1e-9)
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _square(limits):
    """Limits widened to a square around their centre (so an equal-aspect axis fills its box)."""
    (x0, x1), (y0, y1) = limits
    half = 0.5 * max(x1 - x0, y1 - y0)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return (cx - half, cx + half), (cy - half, cy + half)


def _apply_limits(ax, limits, title=None):
    fx.mm_axes(ax, title)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal", adjustable="box")


def _ports(ax, view, deformed_u=None, arrow=True):
    """Supports (black squares), input load (orange arrow) and output port (black circle)."""
    x = view.nodes if deformed_u is None else view.nodes + deformed_u
    handles = []
    if view.fixed.any():
        handles += ax.plot(x[view.fixed, 0], x[view.fixed, 1], "s", color=ROLE_COLOURS["support"],
                           markersize=2.2, linestyle="none", label="supported node", zorder=4)
    if arrow and view.input_node >= 0 and view.load != 0:
        size = float(np.max(np.ptp(view.nodes, axis=0))) if len(view.nodes) else 1.0
        d = np.sign(view.load) * view.input_direction * 0.12 * size
        p = x[view.input_node]
        ax.annotate("", xy=p, xytext=p - d, zorder=5,
                    arrowprops=dict(arrowstyle="-|>", color=ROLE_COLOURS["load"], lw=2.2))
        handles += ax.plot([], [], color=ROLE_COLOURS["load"], lw=2.2, label=f"input load {view.load:.4g} N")
    if view.output_node >= 0:
        handles += ax.plot(*x[view.output_node], "o", color=ROLE_COLOURS["target"], markersize=5,
                           markerfacecolor="white", markeredgewidth=1.4, label="output port", zorder=5)
    return handles


def _panel_size(limits, width, extra_height=1.0):
    """(width, height) in inches of a panel whose equal-aspect axis shows ``limits``."""
    (x0, x1), (y0, y1) = limits
    ratio = min(max((y1 - y0) / max(x1 - x0, 1e-12), 0.25), 2.0)
    return width, width * ratio + extra_height


def design_figure(view, title=""):
    """Best design undeformed (left) and deformed at full load (right), discs in contact hatched.

    A chain whose best design has not been re-analysed yet (no stored
    detail) gets the undeformed panel only, with the stored output path.

    Returns
    -------
    Figure
        Axes in mm; on each the ``mesh`` collection and one circle patch per
        disc, on the deformed one also the undeformed ``outline``.
    """
    analysed = view.source == "detail"
    scale = magnification(view) if analysed else 1.0
    u = scale * view.displacements[-1]
    path = view.path[0] + scale * (view.path - view.path[0]) if len(view.path) else view.path
    limits = _limits([view.nodes, view.nodes + u, path], view.discs)
    w, h = _panel_size(limits, 5.6, 1.6)
    n = 2 if analysed else 1
    fig, axes = plt.subplots(1, n, figsize=(w * n + 0.4, h), dpi=DPI, squeeze=False)
    ax0 = axes[0, 0]
    fx.draw_mesh(ax0, view.nodes, view.cells)
    drawn = fx.draw_discs(ax0, view.discs, view.active[0], view.n_obstacles, numbers=True)
    handles = _ports(ax0, view)
    if not analysed and len(path):
        ax0.plot(path[:, 0], path[:, 1], "-", color=ROLE_COLOURS["path"], lw=1.6, zorder=5)
    _apply_limits(ax0, limits, "undeformed (smoothed reference)" if analysed else
                  "undeformed, with the stored output path (not re-analysed yet)")
    if analysed:
        ax1 = axes[0, 1]
        fx.draw_outline(ax1, view.nodes, view.cells, label="undeformed outline")
        fx.draw_mesh(ax1, view.nodes, view.cells, u, deformed=True)
        drawn += fx.draw_discs(ax1, view.discs, view.active[-1], view.n_obstacles, numbers=True)
        if len(path):
            ax1.plot(path[:, 0], path[:, 1], "-", color=ROLE_COLOURS["path"], lw=1.6, zorder=5)
        _ports(ax1, view, u, arrow=False)
        handles += _self_touch(ax1, view, -1, u)
        level = view.load_factors[-1] if len(view.load_factors) else 0.0
        _apply_limits(ax1, limits, f"deformed at load fraction {level:.3g}{_scale_note(scale)}")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    extra = [Patch(facecolor=ROLE_COLOURS["solid"], label="material")]
    if analysed:
        extra += [Patch(facecolor=ROLE_COLOURS["deformed"], edgecolor=ROLE_COLOURS["edge"], label="deformed"),
                  Line2D([], [], color=ROLE_COLOURS["ghost"], lw=0.8, label="undeformed outline")]
    extra.append(Line2D([], [], color=ROLE_COLOURS["path"], lw=1.6, label="output path"))
    fig.suptitle(title or f"chain {view.chain_id}: best design", fontsize=11)
    fig.tight_layout(rect=(0, 1.1 / h, 1, 1 - 0.3 / h))
    fig.legend(handles=extra + handles + fx.disc_legend_handles(drawn), loc="lower center",
               ncol=5 if analysed else 3, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))
    return fig


def _self_touch(ax, view, level, u):
    """Mark the nodes where members touch each other at ``level`` (crosses); legend handles."""
    touching = getattr(view, "self_touching", None)
    if touching is None or not touching[level].any():
        return []
    x = view.nodes[touching[level]] + u[touching[level]]
    (mark,) = ax.plot(x[:, 0], x[:, 1], "x", color=ROLE_COLOURS["active"], ms=5, mew=1.4, zorder=6,
                      label="members touch")
    return [mark]


def path_figure(view, title=""):
    """Target against traced path on one axis (true scale, mm), kinks and contact onsets marked.

    The target is placed at the undeformed output port (the objective ignores
    translation). Target kinks are crosses; the traced path's contact
    onsets (where a contact-aided kink starts) are diamonds, labelled by disc.
    """
    fig, ax = plt.subplots(figsize=(6.4, 6.0), dpi=DPI)
    t, p = view.target, view.path
    lt = float(np.sum(np.hypot(*np.diff(t, axis=0).T))) if len(t) > 1 else 0.0
    lp = float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0
    ax.plot(t[:, 0], t[:, 1], "--", color=ROLE_COLOURS["target"], lw=1.4, label=f"target ({lt:.3g} mm)")
    if len(view.target_kinks):
        k = view.target[view.target_kinks]
        ax.plot(k[:, 0], k[:, 1], "X", color=ROLE_COLOURS["target"], markersize=9, linestyle="none",
                label="target kink")
        for kink in target_kinks(view.target):  # a kink drawn with several vertices is labelled once
            ax.annotate(f"{kink.turn:+.0f}°", view.target[kink.vertex], xytext=(8, 4), textcoords="offset points",
                        fontsize=8)
    if len(p):
        ax.plot(p[:, 0], p[:, 1], "-o", color=ROLE_COLOURS["path"], lw=1.8, markersize=2.5,
                label=f"traced path ({lp:.3g} mm)")
        ax.plot(*p[0], "o", color="black", markerfacecolor="white", markersize=7, label="undeformed port",
                zorder=5)
    v = view.verified_path
    if len(v):
        lv = float(np.sum(np.hypot(*np.diff(v, axis=0).T)))
        ax.plot(v[:, 0], v[:, 1], "-", color=ROLE_COLOURS["verified"], lw=1.4,
                label=f"verified, subcell {view.verification['subcell']} ({lv:.3g} mm)")
    onsets = [e for e in view.contact_events if e["level"] < len(p)]
    for i, e in enumerate(onsets):
        q = p[e["level"]]
        ax.plot(*q, "D", color=ROLE_COLOURS["active"], markeredgecolor="black", markersize=8, zorder=6,
                label="contact onset" if i == 0 else None)
        ax.annotate(f"disc {e['disc']} at {e['load_factor']:.2f}", q, xytext=(6, -12 - 10 * (i % 3)),
                    textcoords="offset points", fontsize=8)
    limits = _square(_limits([t, p, v], margin=0.12))
    _apply_limits(ax, limits, title or f"chain {view.chain_id}: target and traced output path (true scale)")
    if view.path_error:
        note = path_error_note(view.path_error)
        if len(v):
            e = view.verification["path_error"]
            note += (f"\nverified: Hausdorff {100 * e['hausdorff_rel']:.0f} % of target length, "
                     f"{100 * view.verification['search_gap_rel']:.0f} % from the traced path")
        ax.text(0.02, 0.02, note, transform=ax.transAxes, fontsize=7.5,
                va="bottom", ha="left", family="monospace",
                bbox=dict(boxstyle="round", facecolor="white", alpha=0.85, lw=0.5))
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return fig


def path_error_note(e):
    """The designer's path error as a few lines of text for a figure."""
    lines = [f"Hausdorff {e['hausdorff']:.3g} mm ({100 * e['hausdorff_rel']:.0f} % of target length)",
             f"mean      {e['mean']:.3g} mm ({100 * e['mean_rel']:.0f} %)",
             f"length × {e['length_ratio']:.2f}, direction {e['direction_error']:+.0f}°"]
    for k in e["kinks"]:
        traced = f"{k['traced_turn']:+.0f}°" if np.isfinite(k["traced_turn"]) else "-"
        at = {True: ", at a contact onset", False: ", no contact onset", None: ""}[k["contact_onset"]]
        lines.append(f"kink {100 * k['target_fraction']:.0f} %: turn {k['target_turn']:+.0f}° → {traced}{at}")
    return "\n".join(lines)


def stages_figure(view, levels=None, title=""):
    """Deformed configurations at several load levels (default :func:`campaign.report.summary.stage_levels`).

    Returns
    -------
    Figure
        One axis in mm per level (unused grid cells removed), equal limits.
    """
    levels = stage_levels(view) if levels is None else list(levels)
    levels = levels or [0]
    scale = magnification(view)
    cols = min(len(levels), 3)
    rows = math.ceil(len(levels) / cols)
    shapes = [view.nodes + scale * view.displacements[k] for k in levels]
    path = view.path[0] + scale * (view.path - view.path[0]) if len(view.path) else view.path
    limits = _limits([view.nodes, *shapes, path], view.discs)
    w, h = _panel_size(limits, 4.3, 0.9)
    fig, axes = plt.subplots(rows, cols, figsize=(w * cols, h * rows + 0.5), dpi=DPI, squeeze=False)
    for ax, k, x in zip(axes.flat, levels, shapes):
        fx.draw_outline(ax, view.nodes, view.cells)
        fx.draw_mesh(ax, view.nodes, view.cells, x - view.nodes, deformed=True)
        fx.draw_discs(ax, view.discs, view.active[k], view.n_obstacles)
        if len(path) > k:
            ax.plot(path[: k + 1, 0], path[: k + 1, 1], "-", color=ROLE_COLOURS["path"], lw=1.4, zorder=5)
        touching = np.flatnonzero(view.active[k])
        note = f"; contact: disc {', '.join(map(str, touching))}" if len(touching) else ""
        if _self_touch(ax, view, k, x - view.nodes):
            note += "; members touch (x)"
        _apply_limits(ax, limits, f"load fraction {view.load_factors[k]:.3g} (level {k}){note}")
    for ax in list(axes.flat)[len(levels):]:
        fig.delaxes(ax)
    fig.suptitle(title or f"chain {view.chain_id}: deformed configurations{_scale_note(scale)}; "
                 "grey: undeformed outline, hatched: disc in contact", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / (h * rows + 0.5)))
    return fig


# -- campaign -------------------------------------------------------------------
def _chain_label(rec, context):
    from campaign.report.summary import stem

    return f"chain {rec.chain_id}: {stem(context.target_paths[rec.target])}, rep {rec.replica}"


def convergence_figure(state, title=""):
    """Current (thin) and best (thick) objective against step for every chain on one axis."""
    context = ChainContext(state)
    fig, ax = plt.subplots(figsize=(8.0, 5.0), dpi=DPI)
    values = []
    for i, rec in enumerate(state.chains):
        colour, style = fx.chain_style(i)
        steps = history_series(rec, "step")
        best, current = history_series(rec, "best_objective"), history_series(rec, "current_objective")
        ax.plot(steps, current, style, color=colour, lw=0.7, alpha=0.55)
        ax.plot(steps, best, style, color=colour, lw=2.0, label=_chain_label(rec, context) if i < 12 else None)
        values += [v for v in np.concatenate([best, current]) if np.isfinite(v)]
    _log_if_wide(ax, values)
    ax.plot([], [], color="grey", lw=2.0, label="best (thick)")
    ax.plot([], [], color="grey", lw=0.7, label="current (thin)")
    ax.set_xlabel("step")
    ax.set_ylabel("objective (-)")
    ax.set_title(title or "convergence: objective of the current and best design", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    return fig


def term_figure(state, term=None, title=""):
    """One objective term of each chain's best design against step (default: the dominant term)."""
    term = term or dominant_term(state)
    context = ChainContext(state)
    fig, ax = plt.subplots(figsize=(8.0, 4.6), dpi=DPI)
    values = []
    for i, rec in enumerate(state.chains):
        colour, style = fx.chain_style(i)
        y = history_series(rec, f"best.{term}")
        ax.plot(history_series(rec, "step"), y, style, color=colour, lw=1.6,
                label=_chain_label(rec, context) if i < 12 else None)
        values += [v for v in y if np.isfinite(v)]
    _log_if_wide(ax, values)
    ax.set_xlabel("step")
    ax.set_ylabel(f"{term} (-)")
    ax.set_title(title or f"objective term '{term}' of the best design", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    return fig


def _log_if_wide(ax, values):
    v = np.asarray([x for x in values if x > 0], dtype=float)
    if len(v) and len(v) == len(values) and v.max() / v.min() > 30.0:
        ax.set_yscale("log")


def status_figure(state, title=""):
    """Outcomes of every consumed step, one horizontal bar per status, counts written on the bars."""
    counts = consumed_status_counts(state)
    order = sorted(counts, key=lambda s: (s != "converged", -counts[s], s))
    cols = state.evaluations.columns
    n_used = int(np.count_nonzero(np.asarray(cols["used"], dtype=bool)))
    n_detail = int(np.count_nonzero(np.asarray(cols["detail"], dtype=bool)))
    extra = len(state.evaluations) - n_used - n_detail
    fig, ax = plt.subplots(figsize=(7.5, 0.8 + 0.45 * max(len(order), 2)), dpi=DPI)
    colours = [fx.CHAIN_COLOURS[0] if s == "converged" else ROLE_COLOURS["path"] for s in order]
    bars = ax.barh(order, [counts[s] for s in order], color=colours, edgecolor="black", linewidth=0.5,
                   hatch=None)
    for bar, s in zip(bars, order):
        if s != "converged":
            bar.set_hatch("//")
    ax.bar_label(bars, [str(counts[s]) for s in order], padding=3, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("consumed steps")
    ax.set_ylabel("status")
    ax.margins(x=0.12)
    ax.set_title(title or f"outcomes of {sum(counts.values())} consumed steps\n"
                 f"(not counted: {extra} discarded speculative evaluations, {n_detail} detail re-analyses)",
                 fontsize=9)
    fig.tight_layout()
    return fig


# -- writing ----------------------------------------------------------------------
def write_figures(state, directory, chain_ids=None, term=None):
    """Write the campaign figures and those of ``chain_ids`` (default: every chain) as PNG.

    Returns
    -------
    list of FigureFile
        In the order written: campaign figures, then per chain design, path, stages.
    """
    from campaign.report.summary import find_chain

    os.makedirs(directory, exist_ok=True)
    term = term or dominant_term(state)
    out = []
    campaign = [
        ("convergence.png", convergence_figure(state), "Objective of the current (thin) and best (thick) "
                                                       "design against step, every chain."),
        (f"term-{term}.png", term_figure(state, term), f"Objective term '{term}' of the best design against step."),
        ("status.png", status_figure(state), "Outcomes of every consumed step by status."),
    ]
    for name, fig, caption in campaign:
        out.append(_save(fig, directory, name, caption, None))
    context = ChainContext(state)
    ids = [r.chain_id for r in state.chains] if chain_ids is None else list(chain_ids)
    for cid in ids:
        rec = find_chain(state, cid)
        view = best_view(state, cid, context)
        if view is None or len(view.cells) == 0:
            continue
        head = (f"chain {cid} ({_chain_label(rec, context).split(': ', 1)[1]}): best design, step "
                f"{rec.best['step']}, objective {rec.best['objective']:.4g}")
        figs = [(f"chain{cid:03d}-design.png", design_figure(view, head),
                 "Best design undeformed and deformed at full load; hatched discs are in contact."),
                (f"chain{cid:03d}-path.png", path_figure(view), "Target path (placed at the output port) and "
                 "traced path; crosses: target kinks, diamonds: contact onsets.")]
        if view.source == "detail":  # intermediate configurations need the stored re-analysis
            figs.append((f"chain{cid:03d}-stages.png", stages_figure(view),
                         "Deformed configurations at intermediate loads and at every contact onset."))
        for name, fig, caption in figs:
            out.append(_save(fig, directory, name, caption, cid))
    return out


def _save(fig, directory, name, caption, chain_id):
    path = os.path.join(directory, name)
    fig.savefig(path)
    plt.close(fig)
    return FigureFile(name, path, caption, chain_id)


# -- a picture of the terminal report (README, sharing) ------------------------------
def save_terminal_png(renderable, path, width=120, background="#1E1E1E", foreground="#E6E6E6"):
    """Draw a rich renderable as a terminal screenshot (PNG, Pillow and matplotlib's mono font).

    Parameters
    ----------
    renderable : rich renderable
        What ``console.print`` would show.
    path : str
    width : int
        Terminal columns.
    """
    from matplotlib import font_manager
    from PIL import Image, ImageDraw, ImageFont
    from rich.console import Console

    console = Console(width=width, color_system="truecolor", force_terminal=True, record=False)
    lines = console.render_lines(renderable, console.options.update(width=width), pad=False)
    size = 15
    regular = ImageFont.truetype(font_manager.findfont("DejaVu Sans Mono"), size)
    bold = ImageFont.truetype(font_manager.findfont(
        font_manager.FontProperties(family="DejaVu Sans Mono", weight="bold")), size)
    cell_w = regular.getlength("M")
    ascent, descent = regular.getmetrics()
    cell_h = ascent + descent  # box-drawing glyphs span exactly this: table borders stay joined
    pad = 14
    image = Image.new("RGB", (int(width * cell_w) + 2 * pad, len(lines) * cell_h + 2 * pad), background)
    draw = ImageDraw.Draw(image)
    for row, segments in enumerate(lines):
        col = 0
        for seg in segments:
            if not seg.text:
                continue
            style = seg.style
            colour = foreground
            if style is not None and style.color is not None and not style.color.is_default:
                colour = style.color.get_truecolor(foreground=True).hex
            if style is not None and style.dim:
                colour = "#9A9A9A"
            font = bold if style is not None and style.bold else regular
            draw.text((pad + col * cell_w, pad + row * cell_h), seg.text, font=font, fill=colour)
            col += seg.cell_length
    image.save(path)
    return path


def known_terms():
    """The objective terms a ``--term`` may name."""
    return TERMS
