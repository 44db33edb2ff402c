"""Exports of a chain's best design: outline (SVG, DXF), design and scene files, VTU.

The outline is the boundary of the smoothed continuum the solver analysed:
the loops of boundary edges of the kept cells (an edge of one kept cell only),
over the smoothed node positions, in mm. Cells are counter-clockwise, so each
boundary edge taken in its cell's direction traces the outer boundary
counter-clockwise and every hole clockwise, and the signed loop areas add up
to exactly the summed cell area (interior edges cancel): the area the volume
fraction is computed from.

* SVG: one closed ``<path>`` per loop on the ``outline`` layer, one
  ``<circle>`` per disc on the ``discs`` (design) and ``obstacles`` (scene)
  layers; width, height and coordinates in mm (y flipped to point down, as
  SVG wants), stroke only, for laser cutters and slicers. Discs of radius 0
  (a contact mask with f = 0) cannot touch anything and are left out.
* DXF: an AutoCAD R2010 drawing written with ezdxf: one closed
  ``LWPOLYLINE`` per loop on layer ``OUTLINE``, one ``CIRCLE`` per disc on
  ``DISCS`` / ``OBSTACLES``; ``$INSUNITS`` = 4 (mm), model coordinates as is.
* design YAML: masks and load, floats written exactly, to feed back into
  ``ccm-campaign evaluate``; the scene YAML is the text the campaign used.
* ParaView time series: ``.pvd`` collection of one ``.vtu`` per converged load
  level, the load factor as time (:func:`campaign.report.vtu.write_vtu_series`).
* paths CSV: the output port's path at the search fidelity, at the verification
  fidelity (``evaluation.verify_subcell``) and the target placed at the port, one row per
  point: ``path, load_factor, x_mm, y_mm``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from solver.contact.discs import boundary_edges

#: Every kind of file :func:`export_chain` can write, in the order written.
KINDS = ("svg", "dxf", "design", "scene", "vtu", "paths")
#: Margin around the outline in the SVG (mm).
SVG_MARGIN = 1.0
#: Stroke width in the SVG (mm): a hairline for cutters.
SVG_STROKE = 0.1
#: DXF layer -> ACI colour number.
DXF_LAYERS = {"OUTLINE": 7, "DISCS": 3, "OBSTACLES": 1}


class ExportError(RuntimeError):
    """The chain cannot be exported as asked (no best design, no detail, ...)."""


# -- outline geometry ---------------------------------------------------------
def outline_loops(cells):
    """Closed loops of boundary edges, as node-index arrays (first node not repeated).

    The outer boundary of each connected piece runs counter-clockwise, holes
    clockwise. In a honeycomb every node has three edges, so a boundary node
    has exactly one boundary edge in and one out and the loops are simple
    polygons; in other meshes, a node where two cells touch at a corner only
    is left by the first unused edge.

    Returns
    -------
    list of ndarray of int
        Loops with more edges first (the outer boundary of the region
        normally leads).
    """
    edges = boundary_edges(cells)
    outgoing = {}
    for k, (a, _) in enumerate(edges):
        outgoing.setdefault(int(a), []).append(k)
    used = np.zeros(len(edges), dtype=bool)
    loops = []
    for first in range(len(edges)):
        if used[first]:
            continue
        loop, k = [], first
        while not used[k]:
            used[k] = True
            loop.append(int(edges[k, 0]))
            nxt = [j for j in outgoing.get(int(edges[k, 1]), ()) if not used[j]]
            if not nxt:
                break
            k = nxt[0]
        loops.append(np.array(loop, dtype=np.int64))
    return sorted(loops, key=len, reverse=True)  # stable: ties keep edge order


def polygon_area(points):
    """Signed (shoelace) area of a closed polygon (mm^2): positive counter-clockwise."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    q = np.roll(p, -1, axis=0)
    return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


@dataclass
class Outline:
    """The cutting geometry of one design (mm).

    Attributes
    ----------
    loops : list of ndarray, shape (m_i, 2)
        Closed polylines (last point not repeated): outer boundaries
        counter-clockwise, holes clockwise.
    discs : ndarray, shape (k, 3)
        x, y, radius of every rigid disc; the first ``n_obstacles`` are the scene's.
    n_obstacles : int
    title : str
        Where it came from (written into the files).
    """

    loops: list
    discs: np.ndarray
    n_obstacles: int = 0
    title: str = ""

    @property
    def area(self):
        """Enclosed material area: sum of the signed loop areas (mm^2)."""
        return sum(polygon_area(loop) for loop in self.loops)

    @property
    def bounds(self):
        """(xmin, ymin, xmax, ymax) over loops and discs (mm)."""
        pts = [np.vstack(self.loops)] if self.loops else []
        if len(self.discs):
            d = np.asarray(self.discs, dtype=float)
            pts += [d[:, :2] - d[:, 2:3], d[:, :2] + d[:, 2:3]]
        allp = np.vstack(pts) if pts else np.zeros((1, 2))
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def small_holes(outline, area):
    """Indices of the holes (clockwise loops) enclosing less than ``area`` (mm^2)."""
    return [i for i, loop in enumerate(outline.loops) if -area < polygon_area(loop) < 0.0]


def without_small_holes(outline, area):
    """A copy of ``outline`` without the holes smaller than ``area`` (mm^2).

    Smoothing shrinks a hole of one honeycomb cell to a sliver of about a tenth
    of a millimetre, below a laser's kerf: dropping such holes fills them
    with material (a change of the design that the volume fraction does not see).
    """
    drop = set(small_holes(outline, area))
    loops = [loop for i, loop in enumerate(outline.loops) if i not in drop]
    return Outline(loops, outline.discs, outline.n_obstacles, outline.title)


def outline_of(nodes, cells, discs=np.zeros((0, 3)), n_obstacles=0, title=""):
    """The :class:`Outline` of a smoothed mesh and its discs."""
    nodes = np.asarray(nodes, dtype=float)
    loops = [nodes[loop] for loop in outline_loops(cells)]
    return Outline(loops, np.asarray(discs, dtype=float).reshape(-1, 3), int(n_obstacles), title)


# -- writers ------------------------------------------------------------------
def write_svg(path, outline):
    """Write the outline as SVG in mm (see module docstring)."""
    x0, y0, x1, y1 = outline.bounds
    m = SVG_MARGIN
    width, height = x1 - x0 + 2 * m, y1 - y0 + 2 * m

    def xy(x, y):  # model mm -> SVG mm (y down)
        return f"{x - x0 + m:.6f},{y1 - y + m:.6f}"

    out = [
        '<?xml version="1.0" encoding="UTF-8" standalone="no"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" '
        f'xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" version="1.1" '
        f'width="{width:.6f}mm" height="{height:.6f}mm" viewBox="0 0 {width:.6f} {height:.6f}">',
        f"<title>{_xml(outline.title)}</title>",
        f'<desc>units: mm; model origin at SVG ({m - x0:.6f}, {y1 + m:.6f}), y up in the model</desc>',
        f'<g id="outline" inkscape:groupmode="layer" inkscape:label="outline" fill="none" '
        f'stroke="#000000" stroke-width="{SVG_STROKE}" fill-rule="evenodd">',
    ]
    for i, loop in enumerate(outline.loops):
        points = " L ".join(xy(x, y) for x, y in loop)
        out.append(f'<path id="loop-{i}" d="M {points} Z"/>')
    out.append("</g>")
    for layer, rows in _disc_layers(outline).items():
        colour = "#009E73" if layer == "discs" else "#D55E00"
        out.append(f'<g id="{layer}" inkscape:groupmode="layer" inkscape:label="{layer}" fill="none" '
                   f'stroke="{colour}" stroke-width="{SVG_STROKE}">')
        for i, (x, y, r) in rows:
            cx, cy = xy(x, y).split(",")
            out.append(f'<circle id="{layer}-{i}" cx="{cx}" cy="{cy}" r="{r:.6f}"/>')
        out.append("</g>")
    out.append("</svg>")
    _write_text(path, "\n".join(out) + "\n")


def write_dxf(path, outline):
    """Write the outline as a DXF R2010 drawing in mm with ezdxf (see module docstring)."""
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010", units=units.MM)  # $INSUNITS 4 and metric $MEASUREMENT
    doc.header.custom_vars.append("source", outline.title or "ccm-campaign export")
    layers = {"OUTLINE": DXF_LAYERS["OUTLINE"]}
    for layer in _disc_layers(outline):
        layers[layer.upper()] = DXF_LAYERS[layer.upper()]
    for name, colour in layers.items():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    for loop in outline.loops:
        msp.add_lwpolyline([(float(x), float(y)) for x, y in loop], close=True, dxfattribs={"layer": "OUTLINE"})
    for layer, rows in _disc_layers(outline).items():
        for _, (x, y, r) in rows:
            msp.add_circle((float(x), float(y)), float(r), dxfattribs={"layer": layer.upper()})
    doc.saveas(path)


def _disc_layers(outline):
    """{"obstacles": [(i, disc)], "discs": [(i, disc)]}: non-empty layers, discs of radius 0 (f = 0) left out."""
    rows = [(i, d) for i, d in enumerate(np.asarray(outline.discs, dtype=float).reshape(-1, 3)) if d[2] > 0]
    layers = {"obstacles": [r for r in rows if r[0] < outline.n_obstacles],
              "discs": [r for r in rows if r[0] >= outline.n_obstacles]}
    return {k: v for k, v in layers.items() if v}


def design_yaml(masks, load, header=""):
    """A design file's text (``masks``, ``load``); floats are written so that they read back exactly."""
    import yaml

    data = {"masks": [[float(v) for v in row] for row in np.asarray(masks, dtype=float).reshape(-1, 5)],
            "load": float(load)}
    body = yaml.safe_dump(data, default_flow_style=None, sort_keys=False, width=200)
    comments = "".join(f"# {line}\n" for line in header.splitlines())
    return comments + body


# -- one chain of a store -------------------------------------------------------
def chain_outline(state, chain_id, context=None, without_dead=False):
    """The :class:`Outline` of a chain's best design (smoothed mesh from the store or rebuilt).

    The discs are those the analysis simulated (:func:`campaign.report.summary.shown_discs`).
    ``without_dead`` leaves out the pieces that carry nothing
    (:mod:`campaign.report.fabrication`); pieces whose role is unknown are kept.
    """
    from campaign.report.summary import ChainContext, best_mesh, fabrication_of, find_chain, shown_discs

    context = context or ChainContext(state)
    rec = find_chain(state, chain_id)
    if rec.best is None:
        raise ExportError(f"chain {chain_id} has no best design yet")
    nodes, cells = best_mesh(rec, context)
    if nodes is None:
        raise ExportError(f"chain {chain_id}: the best design leaves no material connected to the supports")
    scene = context.scene(rec.scene)
    if without_dead:
        dead = fabrication_of(rec, context).dead_cells()
        cells = np.delete(cells, dead, axis=0)
    discs = shown_discs(rec, context)
    title = (f"ccm-campaign {state.meta.get('name', '')}: best design of chain {chain_id} "
             f"(step {rec.best['step']}, objective {rec.best['objective']:.6g}), mm")
    return outline_of(nodes, cells, discs, len(scene.obstacle_array), title)


def export_chain(state, chain_id, directory, kinds=KINDS, prefix=None, store_path="", min_hole=0.0,
                 without_dead=False):
    """Write the exports of one chain's best design into ``directory``.

    Parameters
    ----------
    state : CampaignState
    chain_id : int
    directory : str
    kinds : iterable of str
        Any of :data:`KINDS`.
    prefix : str, optional
        File name prefix (default ``chainNNN``).
    store_path : str
        Named in the design file's header.
    min_hole : float
        Leave holes enclosing less than this (mm^2) out of the SVG and DXF
        (default 0: the outline exactly as analysed).
    without_dead : bool
        Leave the pieces that carry nothing out of the SVG and DXF (they take no part
        in the analysis: the analysed mechanism is unchanged).

    Returns
    -------
    dict
        kind -> path written.

    Raises
    ------
    ExportError
        No best design, no continuum, or a time series asked for a chain without a
        current detail (the chain has not finished).
    KeyError
        No such chain.
    """
    from campaign.report.summary import ChainContext, analysed_best, detail_status, find_chain

    context = ChainContext(state)
    rec = find_chain(state, chain_id)
    if rec.best is None:
        raise ExportError(f"chain {chain_id} has no best design yet")
    os.makedirs(directory, exist_ok=True)
    prefix = prefix or f"chain{chain_id:03d}"
    paths = {k: os.path.join(directory, f"{prefix}{suffix}") for k, suffix in (
        ("svg", "-outline.svg"), ("dxf", "-outline.dxf"), ("design", "-design.yaml"),
        ("scene", "-scene.yaml"), ("vtu", ".pvd"), ("paths", "-paths.csv"))}
    kinds = [k for k in KINDS if k in set(kinds)]
    if "vtu" in kinds and detail_status(rec) != "current":
        raise ExportError(f"chain {chain_id} has no analysis of its best design in the store "
                          "(it has not finished); export the design and run "
                          "`ccm-campaign evaluate SCENE --design FILE --vtu OUT.pvd`")
    written = {}
    if "svg" in kinds or "dxf" in kinds:
        outline = chain_outline(state, chain_id, context, without_dead)
        if min_hole > 0:
            outline = without_small_holes(outline, min_hole)
        for kind, writer in (("svg", write_svg), ("dxf", write_dxf)):
            if kind in kinds:
                writer(paths[kind], outline)
                written[kind] = paths[kind]
    if "design" in kinds:
        design, dropped = analysed_best(rec, context)
        header = (f"Best design of chain {chain_id} of campaign {state.meta.get('name', '')!r}"
                  f"{' (' + store_path + ')' if store_path else ''}: step {rec.best['step']}, "
                  f"objective {rec.best['objective']!r}.\n"
                  f"{_dropped_note(design, dropped, _unsimulated(rec, context))}"
                  f"Re-check: ccm-campaign evaluate {os.path.basename(paths['scene'])} "
                  f"--design {os.path.basename(paths['design'])}{_search_fidelity(context)}"
                  f"{_verified_note(rec, context, paths)}")
        _write_text(paths["design"], design_yaml(design.masks, design.load, header))
        written["design"] = paths["design"]
    if "scene" in kinds:
        _write_text(paths["scene"], _scene_header(context, rec.scene) + context.scene_text(rec.scene))
        written["scene"] = paths["scene"]
    if "vtu" in kinds:
        from campaign.report.vtu import write_vtu_series

        d = rec.detail
        write_vtu_series(paths["vtu"], np.asarray(d["nodes"]), np.asarray(d["cells"]),
                         np.asarray(d["displacements"]), np.asarray(d["load_factors"]))
        written["vtu"] = paths["vtu"]
    if "paths" in kinds:
        _write_text(paths["paths"], paths_csv(rec, context))
        written["paths"] = paths["paths"]
    return written


def paths_csv(rec, context):
    """The search path, the verified path and the target as CSV text (see the module docstring)."""
    import csv
    import io

    best = np.asarray(rec.best["path"], dtype=float).reshape(-1, 2)
    factors = np.asarray(rec.detail["load_factors"], dtype=float) if rec.detail is not None else np.zeros(0)
    rows = [("search", f, *p) for f, p in zip(factors if len(factors) == len(best) else [np.nan] * len(best), best)]
    v = rec.verified
    if v is not None and v.get("step") == rec.best["step"]:
        label = f"verified subcell {int(v['subcell'])}"
        rows += [(label, f, *p) for f, p in zip(np.asarray(v.get("load_factors", [])),
                                               np.asarray(v.get("path", np.zeros((0, 2)))).reshape(-1, 2))]
    target = context.target(rec.target).points
    origin = best[0] if len(best) else target[0]
    rows += [("target", np.nan, *p) for p in target - target[0] + origin]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(("path", "load_factor", "x_mm", "y_mm"))
    writer.writerows((name, repr(float(f)), repr(float(x)), repr(float(y))) for name, f, x, y in rows)
    return out.getvalue()


def _search_fidelity(context):
    """The re-check's ``--fidelity`` option when the campaign searched at another ``fidelity.subcell``."""
    subcell = (context.config().get("evaluation") or {}).get("subcell")
    return "" if subcell is None else f" --fidelity subcell={int(subcell)}"


def _verified_note(rec, context, paths):
    """Header lines on the best design's verification (empty without one)."""
    from campaign.report.summary import verification_summary

    v = verification_summary(rec, context)
    if v is None or not v["current"]:
        return ""
    e = v["path_error"]
    if e:
        from campaign.report.summary import best_path_error

        search = (best_path_error(rec, context) or {}).get("hausdorff_rel", float("nan"))
        result = (f"path error {e['hausdorff_rel']:.3g} of the target length (the search's analysis: {search:.3g}); "
                  f"the paths differ by up to {v['search_gap_rel']:.3g} of it")
    else:
        result = v["status"] + (f" ({v['message']})" if v["message"] else "")
    return (f"\nVerified with fidelity.subcell {v['subcell']} (quadratic triangles, docs/accuracy.md): {result}.\n"
            f"Re-check the verification: ccm-campaign evaluate {os.path.basename(paths['scene'])} "
            f"--design {os.path.basename(paths['design'])} --fidelity subcell={v['subcell']} --deadline 600")


def _unsimulated(rec, context):
    """Indices of the best design's discs too small to be simulated (none for the synthetic evaluator)."""
    if context.evaluator == "synthetic":
        return ()
    from solver import Design
    from solver.contact.discs import unsimulated_discs

    return unsimulated_discs(context.scene(rec.scene), Design(rec.best["masks"], rec.best["load"]))


def _dropped_note(design, dropped, tiny=()):
    """Header lines naming the masks whose disc the analysis left out ("" if none)."""
    note = ""
    if len(dropped):
        rows = ", ".join(str(int(r)) for r in design.disc_masks[dropped])
        note += (f"The disc of mask(s) {rows} (0-based rows) met the material at rest and was left out of the "
                 "analysis (evaluation.rest_overlap: drop): those masks hold f = 0 here, as analysed.\n")
    if len(tiny):
        rows = ", ".join(str(int(r)) for r in design.disc_masks[tiny])
        note += (f"The disc of mask(s) {rows} (0-based rows) was no larger than the contact's penetration "
                 "tolerance, which the analysis never simulates: f = 0 here, as analysed.\n")
    return note


def _scene_header(context, index):
    """Comment lines saying how the campaign changed the scene for its analyses ("" if it did not)."""
    evaluation = context.config().get("evaluation") or {}
    mode, subcell = evaluation.get("rest_overlap", "scene"), evaluation.get("subcell")
    lines = ""
    if mode not in (None, "scene"):
        lines += (f"# The campaign analysed this scene with contact.rest_overlap: {mode} "
                  "(its evaluation.rest_overlap).\n"
                  "# The exported design holds only the discs that were analysed, so it re-checks with this file "
                  "as it is.\n")
    if subcell is not None:
        lines += (f"# The campaign analysed it with fidelity.subcell: {subcell} (its evaluation.subcell); the "
                  "design's re-check command passes it.\n")
    return lines


def _write_text(path, text):
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)


def _xml(text):
    from xml.sax.saxutils import escape

    return escape(str(text))
