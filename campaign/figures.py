"""Matplotlib figures of one analysis (Agg backend: no display needed)."""

from __future__ import annotations

import matplotlib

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
