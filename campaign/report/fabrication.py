"""Fabrication check of a design: pieces, material that carries nothing, feature sizes.

What a designer needs to know before cutting or printing the part that was analysed
(lengths in mm, areas in mm^2):

* **Pieces.** Cells that share a node form one piece (in a honeycomb two cells that
  share a node share an edge). A piece is ``mechanism`` when it holds the input port
  (it carries the load to the output and to its supports), ``touched`` when the
  mechanism presses on it (one of its nodes is in self-contact at some converged
  level: it carries contact load to its own support), ``dead`` otherwise: material
  held only by a support that carries nothing and can be left out (``export
  --without-dead``) without changing the analysis. ``touched`` needs the stored
  re-analysis; without it such a piece is reported ``unknown``.
* **Thinnest member and narrowest gap.** From the midpoint and the vertices of every
  boundary edge a ray is cast along the inward normal (into the material) and the
  outward normal (into the void); the distance to the first boundary it meets is the
  local thickness or gap. Their minima over the outline are the thinnest member and the
  narrowest gap, with where they are. A gap across a hole that smoothing shrank to a
  sliver counts (a cutter cannot make it either).
* **Disc clearance.** Smallest distance from each disc's surface to the material at
  rest (a pin must clear its hole by a cut's width).
* **Closest approach of members that touch.** From the stored re-analysis: the largest
  overlap of a touching pair at any converged level, as a signed gap (mm, negative: the
  contact's regularisation lets the surfaces overlap that much), for member against
  member and for member against disc. None when nothing touches.
* **Verdict.** Against a process minimum ``min_feature`` (mm) the user sets: members
  thinner, gaps narrower or disc clearances smaller than that fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver.contact.discs import boundary_edges

#: Roles of a piece, in the order they are listed.
ROLES = ("mechanism", "touched", "unknown", "dead")


@dataclass
class Piece:
    """One connected piece of material.

    Attributes
    ----------
    cells : ndarray of int
        Indices of its cells.
    area : float
        mm^2.
    role : str
        One of :data:`ROLES`.
    supported : bool
        It holds a supported node.
    """

    cells: np.ndarray
    area: float
    role: str
    supported: bool


@dataclass
class FabricationCheck:
    """The fabrication check of one design (see the module docstring).

    Attributes
    ----------
    pieces : list of Piece
        Largest first.
    area : float
        Material area (mm^2).
    carrying_area : float
        Area of the pieces that are not ``dead`` (mm^2).
    thinnest_member, narrowest_gap : float
        mm (inf when there is none, e.g. no hole and a single convex piece).
    thinnest_at, gap_at : ndarray, shape (2,)
        Where they are (mm).
    disc_clearance : ndarray, shape (k,)
        Gap from each simulated disc's surface to the material at rest (mm).
    member_approach, disc_approach : float or None
        Closest approach of touching members, of a member and a disc: minus the largest
        penetration at any converged level (mm); None when nothing touches or unknown.
    min_feature : float or None
        The process minimum the verdict is against (mm).
    failures : list of str
        What fails ``min_feature`` (empty: it passes, or no minimum was set).
    """

    pieces: list
    area: float
    carrying_area: float
    thinnest_member: float
    thinnest_at: np.ndarray
    narrowest_gap: float
    gap_at: np.ndarray
    disc_clearance: np.ndarray
    member_approach: float | None = None
    disc_approach: float | None = None
    min_feature: float | None = None
    failures: list = field(default_factory=list)

    def counts(self):
        """{role: number of pieces} for every role present."""
        out = {}
        for p in self.pieces:
            out[p.role] = out.get(p.role, 0) + 1
        return {r: out[r] for r in ROLES if r in out}

    def dead_cells(self):
        """Indices of the cells of ``dead`` pieces."""
        dead = [p.cells for p in self.pieces if p.role == "dead"]
        return np.concatenate(dead) if dead else np.zeros(0, dtype=np.int64)

    def as_dict(self):
        """JSON-ready summary (no cell lists)."""
        clearance = float(self.disc_clearance.min()) if len(self.disc_clearance) else None
        return {
            "pieces": len(self.pieces), "roles": self.counts(),
            "piece_areas": [p.area for p in self.pieces], "piece_roles": [p.role for p in self.pieces],
            "area": self.area, "carrying_area": self.carrying_area,
            "dead_area": self.area - self.carrying_area,
            "thinnest_member": _finite_or_none(self.thinnest_member),
            "thinnest_at": [float(v) for v in self.thinnest_at],
            "narrowest_gap": _finite_or_none(self.narrowest_gap), "gap_at": [float(v) for v in self.gap_at],
            "disc_clearance": clearance, "member_approach": self.member_approach,
            "disc_approach": self.disc_approach, "min_feature": self.min_feature, "failures": list(self.failures),
            "passes": (not self.failures) if self.min_feature is not None else None,
        }


def _finite_or_none(x):
    return float(x) if np.isfinite(x) else None


# -- pieces ---------------------------------------------------------------------------
def cell_pieces(cells, n_nodes):
    """Connected pieces of a polygon mesh (cells sharing a node).

    Parameters
    ----------
    cells : ndarray of int, shape (c, v)
    n_nodes : int

    Returns
    -------
    ndarray of int, shape (c,)
        Piece label of each cell, 0..n_pieces-1, in order of the first cell.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    cells = np.asarray(cells, dtype=np.int64)
    c, v = cells.shape
    if c == 0:
        return np.zeros(0, dtype=np.int64)
    incidence = coo_matrix((np.ones(c * v), (np.repeat(np.arange(c), v), cells.ravel())), shape=(c, n_nodes))
    adjacency = (incidence @ incidence.T).tocsr()
    _, labels = connected_components(adjacency, directed=False)
    _, first = np.unique(labels, return_index=True)
    renumber = np.empty(len(first), dtype=np.int64)
    renumber[np.argsort(np.argsort(first))] = np.arange(len(first))  # label order = first cell order
    return renumber[labels]


def classify_pieces(nodes, cells, fixed, input_node, touching=None):
    """The :class:`Piece` list of a mesh, largest first.

    Parameters
    ----------
    nodes : ndarray, shape (p, 2)
    cells : ndarray of int, shape (c, v)
    fixed : ndarray of bool, shape (p,)
        Supported nodes.
    input_node : int
        Node of the input port (-1 if unknown: no piece is ``mechanism``).
    touching : ndarray of bool, shape (n+1, p) or (p,), optional
        Nodes in self-contact, per converged level; None when not recorded.
    """
    from solver.geometry.continuum import cell_areas

    labels = cell_pieces(cells, len(nodes))
    areas = cell_areas(nodes, cells)
    touched = None if touching is None else np.asarray(touching, dtype=bool).reshape(-1, len(nodes)).any(axis=0)
    pieces = []
    for k in range(int(labels.max()) + 1 if len(labels) else 0):
        members = np.flatnonzero(labels == k)
        piece_nodes = np.unique(cells[members])
        if input_node >= 0 and input_node in piece_nodes:
            role = "mechanism"
        elif touched is None:
            role = "unknown"
        else:
            role = "touched" if touched[piece_nodes].any() else "dead"
        pieces.append(Piece(members, float(areas[members].sum()), role, bool(fixed[piece_nodes].any())))
    return sorted(pieces, key=lambda p: -p.area)


# -- feature sizes ---------------------------------------------------------------------
def ray_distances(origins, directions, a, b, skip=None):
    """Distance along each ray to the first segment it meets (inf if none).

    Parameters
    ----------
    origins, directions : ndarray, shape (m, 2)
        Ray starts (mm) and unit directions.
    a, b : ndarray, shape (e, 2)
        Segment ends (mm).
    skip : ndarray of bool, shape (m, e), optional
        Pairs not to test (the segments a ray starts on).

    Returns
    -------
    ndarray, shape (m,)
    """
    e = b - a  # (e, 2)
    w = a[None, :, :] - origins[:, None, :]  # (m, e, 2)
    d = directions[:, None, :]
    denom = d[..., 0] * e[None, :, 1] - d[..., 1] * e[None, :, 0]  # cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom  # along the ray
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / denom  # along the segment
    scale = float(np.abs(e).max()) if len(e) else 1.0
    hit = (np.abs(denom) > 1e-12) & (s > 1e-9 * scale) & (u >= 0.0) & (u <= 1.0)
    if skip is not None:
        hit &= ~skip
    return np.where(hit, s, np.inf).min(axis=1) if hit.shape[1] else np.full(len(origins), np.inf)


def feature_sizes(nodes, cells, chunk=512):
    """Thinnest member and narrowest gap of a mesh's outline (see the module docstring).

    Returns
    -------
    (thinnest, where) and (narrowest, where) : (float, ndarray of shape (2,)) each
        mm; inf and NaN positions when no ray meets a boundary.
    """
    edges = boundary_edges(cells)
    nodes = np.asarray(nodes, dtype=float)
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    t = b - a
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    inward = np.column_stack([-t[:, 1], t[:, 0]])  # cells run counter-clockwise: material on the left
    vertex_normal = _vertex_normals(edges, inward, len(nodes))
    starts = np.flatnonzero(np.isfinite(vertex_normal[:, 0]))
    origins = np.vstack([0.5 * (a + b), nodes[starts]])
    normals = np.vstack([inward, vertex_normal[starts]])
    on = np.vstack([np.eye(len(edges), dtype=bool),  # a ray is not tested on the edges it starts on
                    (edges[None, :, 0] == starts[:, None]) | (edges[None, :, 1] == starts[:, None])])
    result = []
    for sign in (1.0, -1.0):  # into the material, then into the void
        dist = np.concatenate([
            ray_distances(origins[i:i + chunk], sign * normals[i:i + chunk], a, b, on[i:i + chunk])
            for i in range(0, len(origins), chunk)]) if len(origins) else np.zeros(0)
        if len(dist) == 0 or not np.isfinite(dist.min()):
            result.append((np.inf, np.full(2, np.nan)))
            continue
        k = int(np.argmin(dist))
        result.append((float(dist[k]), origins[k] + 0.5 * dist[k] * sign * normals[k]))
    return result[0], result[1]


def _vertex_normals(edges, normals, n_nodes):
    """Unit mean of the normals of the two boundary edges at each boundary node (NaN elsewhere)."""
    total = np.zeros((n_nodes, 2))
    np.add.at(total, edges[:, 0], normals)
    np.add.at(total, edges[:, 1], normals)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(length > 1e-12, total / length, np.nan)


# -- the check ---------------------------------------------------------------------------
def fabrication_check(nodes, cells, fixed, input_node, discs=np.zeros((0, 3)), touching=None,
                      min_feature=None, member_approach=None, disc_approach=None):
    """The :class:`FabricationCheck` of a smoothed mesh, its supports and its discs.

    Parameters
    ----------
    nodes : ndarray, shape (p, 2)
    cells : ndarray of int, shape (c, v), counter-clockwise
    fixed : ndarray of bool, shape (p,)
    input_node : int
    discs : ndarray, shape (k, 3)
        Discs as analysed (radius 0: not simulated, left out of the clearance).
    touching : ndarray of bool, shape (n+1, p), optional
    min_feature : float, optional
        Process minimum (mm).
    member_approach, disc_approach : float, optional
        Closest approach of touching members, of a member and a disc (mm), when known.
    """
    from solver.contact.discs import rest_overlaps

    nodes, cells = np.asarray(nodes, dtype=float), np.asarray(cells, dtype=np.int64)
    pieces = classify_pieces(nodes, cells, np.asarray(fixed, dtype=bool), int(input_node), touching)
    (thin, thin_at), (gap, gap_at) = feature_sizes(nodes, cells)
    discs = np.asarray(discs, dtype=float).reshape(-1, 3)
    discs = discs[discs[:, 2] > 0]
    inside, clearance = rest_overlaps(nodes, boundary_edges(cells), discs, 0.0)
    clearance = np.where(inside, -np.inf, clearance)
    area = sum(p.area for p in pieces)
    check = FabricationCheck(
        pieces=pieces, area=area, carrying_area=sum(p.area for p in pieces if p.role != "dead"),
        thinnest_member=thin, thinnest_at=thin_at, narrowest_gap=gap, gap_at=gap_at,
        disc_clearance=clearance, member_approach=member_approach, disc_approach=disc_approach,
        min_feature=min_feature,
    )
    if min_feature is not None:
        check.failures = _failures(check, float(min_feature))
    return check


def _failures(check, minimum):
    out = []
    if check.thinnest_member < minimum:
        x, y = check.thinnest_at
        out.append(f"thinnest member {check.thinnest_member:.3g} mm at ({x:.3g}, {y:.3g}) mm")
    if check.narrowest_gap < minimum:
        x, y = check.gap_at
        out.append(f"narrowest gap {check.narrowest_gap:.3g} mm at ({x:.3g}, {y:.3g}) mm")
    tight = int(np.count_nonzero(check.disc_clearance < minimum))
    if tight:
        smallest = check.disc_clearance.min()
        worst = "a disc's centre is inside the material" if smallest == -np.inf else f"smallest {smallest:.3g} mm"
        out.append(f"{tight} disc(s) clear the material by less ({worst})")
    return out


# -- text -------------------------------------------------------------------------------
def pieces_text(f):
    return ", ".join(f"{n} {role}" for role, n in f["roles"].items())


def verdict_text(f, markup=True):
    """``passes``, ``FAILS: what`` against the process minimum, or a dash without one."""
    if f["min_feature"] is None:
        return "- (no --min-feature)"
    fails = "[bold red]FAILS[/]" if markup else "FAILS"
    return f"passes {f['min_feature']:g} mm" if not f["failures"] else f"{fails}: " + "; ".join(f["failures"])


def fabrication_text(f, dropped=(), markup=True):
    """One paragraph of the fabrication check (``report --chain``, ``export``)."""
    if not f:
        return "-"
    numbers = ", ".join(str(i) for i in dropped[:8]) + (", ..." if len(dropped) > 8 else "")
    left = (f"; {len(dropped)} disc(s) ({numbers}) met the material at rest: left out of the analysis "
            "and of every export" if len(dropped) else "")
    return (f"{f['pieces']} piece(s): {pieces_text(f)}; material {_number(f['area'], 4)} mm², of it "
            f"{_number(f['dead_area'], 4)} mm² dead; thinnest member {_number(f['thinnest_member'], 3)} mm, "
            f"narrowest gap {_number(f['narrowest_gap'], 3)} mm, smallest disc clearance "
            f"{_number(f['disc_clearance'], 3)} mm{_approach_text(f)}{left}; {verdict_text(f, markup)}")


def _approach_text(f):
    parts = [f"{what} {_number(f.get(key), 3)} mm" for what, key in
             (("member-member", "member_approach"), ("member-disc", "disc_approach")) if f.get(key) is not None]
    return "; closest approach when touching: " + ", ".join(parts) if parts else ""


def _number(x, digits=6):
    return f"{x:.{digits}g}" if isinstance(x, (int, float)) and np.isfinite(x) else "-"
