"""Matplotlib figures of one analysis (Agg backend: no display needed)."""

from __future__ import annotations

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

#: Okabe–Ito colour-blind-safe palette.
COLOURS = {"undeformed": "#BBBBBB", "deformed": "#0072B2", "path": "#D55E00", "disc": "#009E73",
           "active": "#CC79A7", "target": "#000000"}


def draw_analysis(result, ax=None, title=None):
    """Undeformed and deformed continuum, the traced path and the discs, on one axis (mm)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 6), dpi=120)
    ax.add_collection(PolyCollection(result.nodes[result.cells], facecolor=COLOURS["undeformed"],
                                     edgecolor="white", linewidth=0.3, label="undeformed"))
    if len(result.displacements):
        deformed = result.nodes + result.displacements[-1]
        ax.add_collection(PolyCollection(deformed[result.cells], facecolor="none",
                                         edgecolor=COLOURS["deformed"], linewidth=0.4, label="deformed"))
    active = result.contact[-1].active if result.contact else None
    for i, (x, y, r) in enumerate(result.discs):
        if i in set(result.dropped_discs):  # left out of the analysis: not part of what was analysed
            continue
        touched = active is not None and i < len(active) and active[i]
        ax.add_patch(Circle((x, y), r, facecolor=COLOURS["active" if touched else "disc"], alpha=0.6,
                            edgecolor="black", linewidth=0.5))
    if len(result.path):
        ax.plot(result.path[:, 0], result.path[:, 1], "-o", color=COLOURS["path"], markersize=2,
                linewidth=1.2, label="output path")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title or f"{result.status.value}, volume fraction {result.volume_fraction:.3f}")
    ax.legend(loc="upper right", fontsize=7)
    return ax


def save_analysis_png(result, path, title=None):
    fig, ax = plt.subplots(figsize=(7, 6), dpi=120)
    draw_analysis(result, ax, title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# -- primitives shared by the report figures (campaign/report/figures.py) -------
#: Okabe–Ito colours by role, beyond those of :func:`draw_analysis`.
ROLE_COLOURS = {
    "solid": "#BBBBBB",      # undeformed material
    "deformed": "#56B4E9",   # deformed material (sky blue), outlined in blue
    "edge": "#0072B2",
    "ghost": "#777777",      # outline of the undeformed continuum behind a deformed one
    "disc": "#009E73",       # a design disc not in contact
    "active": "#CC79A7",     # a disc in contact (also hatched)
    "obstacle": "#444444",   # a disc fixed by the scene
    "load": "#E69F00",
    "path": "#D55E00",
    "verified": "#0072B2",   # the traced path at the verification fidelity (path figures only)
    "target": "#000000",
    "support": "#000000",
}
#: Line colours of chains 0, 1, ... (Okabe–Ito, yellow last: it is faint on white).
CHAIN_COLOURS = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#000000", "#F0E442")
#: Line styles cycled after the colours run out, so up to 32 chains stay distinct.
CHAIN_STYLES = ("-", "--", "-.", ":")


def chain_style(index):
    """Colour and line style of the ``index``-th chain in a multi-chain plot."""
    return CHAIN_COLOURS[index % len(CHAIN_COLOURS)], CHAIN_STYLES[(index // len(CHAIN_COLOURS)) % 4]


def mm_axes(ax, title=None):
    """Equal aspect, axes labelled in mm, limits from the data."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def draw_mesh(ax, nodes, cells, displacement=None, deformed=False, label=None):
    """The continuum's cells as filled polygons at ``nodes + displacement`` (mm).

    Returns the :class:`~matplotlib.collections.PolyCollection` (``gid="mesh"``).
    """
    x = nodes if displacement is None else nodes + displacement
    face = ROLE_COLOURS["deformed" if deformed else "solid"]
    edge = ROLE_COLOURS["edge"] if deformed else "white"
    coll = PolyCollection(x[cells], facecolor=face, edgecolor=edge, linewidth=0.25, label=label, zorder=1)
    coll.set_gid("mesh")
    ax.add_collection(coll)
    return coll


def draw_outline(ax, nodes, cells, displacement=None, colour=None, linewidth=0.6, label=None, style="-"):
    """The boundary of the continuum (loops of boundary edges) as lines (mm).

    Returns the :class:`~matplotlib.collections.LineCollection` (``gid="outline"``).
    """
    from matplotlib.collections import LineCollection

    from campaign.report.export import outline_loops

    x = nodes if displacement is None else nodes + displacement
    loops = [x[np.append(loop, loop[0])] for loop in outline_loops(cells)]
    coll = LineCollection(loops, colors=colour or ROLE_COLOURS["ghost"], linewidths=linewidth,
                          linestyles=style, label=label, zorder=2)
    coll.set_gid("outline")
    ax.add_collection(coll)
    return coll


def draw_discs(ax, discs, active=None, n_obstacles=0, numbers=False):
    """Rigid discs as circles: scene obstacles dark grey, design discs green, active ones hatched purple.

    Parameters
    ----------
    discs : ndarray, shape (k, 3)
        x, y, radius (mm); the first ``n_obstacles`` are the scene's.
    active : ndarray of bool, shape (k,), optional
        Discs in contact.
    numbers : bool
        Write each disc's index next to it.

    Returns
    -------
    list of Circle
        One patch per disc, in order (a disc of radius 0, f = 0, is an
        invisible patch); ``gid`` is ``obstacle``, ``disc`` or ``active``.
    """
    patches = []
    for i, (x, y, r) in enumerate(np.asarray(discs, dtype=float).reshape(-1, 3)):
        touched = active is not None and i < len(active) and bool(active[i])
        kind = "active" if touched else ("obstacle" if i < n_obstacles else "disc")
        patch = Circle((x, y), r, facecolor=ROLE_COLOURS[kind], alpha=0.85 if touched else 0.6,
                       edgecolor="black", linewidth=1.2 if touched else 0.6, hatch="////" if touched else None,
                       zorder=3)
        patch.set_gid(kind)
        ax.add_patch(patch)
        patches.append(patch)
        if numbers and r > 0:
            ax.annotate(str(i), (x + r, y + r), fontsize=6, zorder=6)
    return patches


def disc_legend_handles(discs_drawn):
    """Legend proxies for the kinds of disc present in ``discs_drawn`` (patches of :func:`draw_discs`)."""
    from matplotlib.patches import Patch

    labels = {"obstacle": "scene disc", "disc": "disc, no contact", "active": "disc in contact"}
    kinds = {p.get_gid() for p in discs_drawn}
    return [Patch(facecolor=ROLE_COLOURS[k], edgecolor="black", hatch="////" if k == "active" else None,
                  alpha=0.7, label=labels[k]) for k in ("obstacle", "disc", "active") if k in kinds]
