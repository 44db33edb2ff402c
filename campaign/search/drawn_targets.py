"""Target paths drawn in CAD: one SVG shape or one DXF polyline, sampled to points (mm).

A target file may give, instead of ``points``::

    drawing:
      file: kink.svg   # .svg or .dxf, relative to the target file
      id: target       # SVG only: the id of the shape to read (needed if it holds several)
      layer: TARGET    # DXF only: the layer of the polyline to read (needed if it holds several)
      spacing: 0.05    # mm between samples along curves (default 0.05)
      scale: 1.0       # mm per drawing unit (SVG default 1; DXF default from $INSUNITS)

Choices where the formats leave room:

* **Units.** SVG user units are taken as mm (``scale`` 1). A DXF is in the unit
  its ``$INSUNITS`` header names (unitless or absent: mm). ``scale`` overrides both.
* **Orientation.** SVG's y axis points down the page; it is flipped, so that
  the target looks as drawn. DXF's y axis already points up.
* **Origin.** The first point of the shape (its start as drawn) is moved to
  the origin, the undeformed output port.
* **Sampling.** Every vertex and segment end is kept exactly, so a kink stays
  a kink and straight segments are not subdivided. A curve (SVG cubic,
  quadratic, arc; DXF bulge arc, SPLINE) is cut into ``ceil(length /
  spacing)`` pieces of equal arc length.
* **Closed shapes are refused** (SVG ``Z``, polygon, rect, circle, ellipse; a
  DXF closed flag): where a closed figure starts is the drawing program's
  choice, and a target's start is the undeformed port.

The samples then pass the same checks as a point list
(:meth:`campaign.search.targets.TargetPath.from_mapping`).
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings
from dataclasses import dataclass

import numpy as np

from solver.inputs.errors import InputError
from solver.inputs.schema import Reader
from solver.inputs.yamlio import MAX_FILE_BYTES

#: Keys of a ``drawing`` mapping.
KEYS = ("file", "id", "layer", "spacing", "scale")
#: Drawing formats by file extension, with the selector key that belongs to each.
FORMATS = {".svg": "id", ".dxf": "layer"}
#: Default largest distance between samples along a curve (mm).
DEFAULT_SPACING = 0.05
#: SVG elements read as shapes; the closed ones are listed so they can be selected and refused by name.
SVG_OPEN = ("path", "polyline", "line")
SVG_CLOSED = ("polygon", "rect", "circle", "ellipse")
#: DXF entities read as paths (others, such as LINE, ARC, TEXT, are reference geometry and ignored).
DXF_TYPES = ("LWPOLYLINE", "POLYLINE", "SPLINE")
#: Dense evaluations per sample when a SPLINE's arc length is inverted numerically.
SPLINE_OVERSAMPLING = 64

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


@dataclass(frozen=True)
class _Reading:
    """What every step of reading one drawing needs: where it is, for messages, and how densely to sample.

    Attributes
    ----------
    path : str
        The drawing file (absolute).
    source : str or None
        The target file naming it; errors name it as their file.
    spacing : float
        Largest distance between samples along a curve (mm).
    max_points : int
        Cap on the number of samples (the point cap of a target).
    """

    path: str
    source: str | None
    spacing: float
    max_points: int

    def error(self, field, problem):
        """An InputError for ``field`` of the target file, naming the drawing."""
        return InputError(field, f"{self.path}: {problem}", self.source)

    def counts(self, lengths, curved):
        """:func:`piece_counts` with this reading's spacing and cap."""
        return piece_counts(lengths, curved, self.spacing, self.max_points, self.source)


# -- the drawing mapping ----------------------------------------------------------
def drawing_reader(spec, source):
    """The validated ``drawing`` mapping: keys known, ``file`` a name with a known extension.

    Parameters
    ----------
    spec : object
        The parsed value of the ``drawing`` key.
    source : str or None
        The target file (for messages and to resolve ``file``).

    Returns
    -------
    reader : solver.inputs.schema.Reader
    extension : str
        ``".svg"`` or ``".dxf"``.
    """
    r = Reader(spec, "drawing", source, KEYS)
    name = r.raw("file")
    if not r.has("file"):
        raise r.error("file", "missing (an .svg or .dxf file, relative to the target file)")
    if not isinstance(name, str) or not name:
        raise r.error("file", f"must be a file name, got {name!r}")
    ext = os.path.splitext(name)[1].lower()
    if ext not in FORMATS:
        raise r.error("file", f"must end in {' or '.join(FORMATS)}, got {name!r}")
    for other_ext, key in FORMATS.items():
        if other_ext != ext and r.has(key):
            raise r.error(key, f"applies to {other_ext} drawings only (this one is {ext})")
    return r, ext


def drawing_path(spec, source):
    """Absolute, normalised path of the drawing named by ``spec`` (no file is read).

    ``file`` is relative to the directory of ``source`` (the target file), as
    every file a campaign references is relative to the file naming it.
    """
    r, _ = drawing_reader(spec, source)
    return _resolve(r.raw("file"), source)


def _resolve(name, source):
    base = os.path.dirname(os.path.abspath(source)) if source else os.getcwd()
    return os.path.normpath(os.path.join(base, os.path.expanduser(name)))


def read_drawing_text(path, source):
    """The text of the drawing file ``path`` (named in messages as ``drawing.file`` of ``source``).

    SVG must be UTF-8. A DXF that is not UTF-8 is decoded with the code page
    its header names (DXF before R2007); binary DXF is refused.

    Raises
    ------
    InputError
        If the file is missing, unreadable, larger than
        :data:`solver.inputs.yamlio.MAX_FILE_BYTES`, binary, or not decodable.
    """
    if not os.path.isfile(path):
        raise InputError("drawing.file", f"file not found: {path}", source)
    try:
        size = os.path.getsize(path)
        if size > MAX_FILE_BYTES:
            raise InputError("drawing.file", f"{path}: too large ({size} bytes > {MAX_FILE_BYTES})", source)
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as err:
        raise InputError("drawing.file", f"{path}: cannot read ({err.strerror})", source) from None
    if b"\x00" in raw[:4096] or raw.startswith(b"AutoCAD Binary DXF"):
        raise InputError("drawing.file", f"{path}: is binary; save the drawing as text (SVG, ASCII DXF)", source)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        if path.lower().endswith(".dxf"):
            return _dxf_legacy_text(raw, path, source)
        raise InputError("drawing.file", f"{path}: is not UTF-8 text", source) from None


def _dxf_legacy_text(raw, path, source):
    import ezdxf

    try:
        encoding = ezdxf.dxf_stream_info(io.StringIO(raw.decode("utf-8", errors="ignore"))).encoding
        return raw.decode(encoding)
    except Exception:  # any failure here means the bytes cannot be read as a DXF
        raise InputError("drawing.file", f"{path}: is neither UTF-8 nor in the code page its header names",
                         source) from None


def drawn_points(spec, max_points, source=None, files=None):
    """The samples of the drawn target path, first point at the origin (mm).

    Parameters
    ----------
    spec : object
        The parsed value of the target file's ``drawing`` key (see the module docstring).
    max_points : int
        Most samples accepted; checked before sampling, so that a tiny
        ``spacing`` is refused at once instead of filling the memory.
    source : str, optional
        The target file: ``drawing.file`` is relative to its directory, and
        errors name it.
    files : mapping of str to str, optional
        Texts of referenced files by absolute path (a campaign's carried
        files). The drawing is read from here if present, else from disk.

    Returns
    -------
    ndarray, shape (q, 2)
        Sample points (mm) in drawing order, ``points[0] == (0, 0)``. Not yet
        checked for finiteness or size: the caller validates them as it does
        a point list.

    Raises
    ------
    InputError
        Naming ``drawing.<key>`` and ``source``.
    """
    r, ext = drawing_reader(spec, source)
    spacing = r.number("spacing", DEFAULT_SPACING, low=0.0, high=1000.0, low_open=True)
    scale = r.number("scale", low=0.0, low_open=True) if r.has("scale") else None
    selector = _selector(r, FORMATS[ext])
    path = _resolve(r.raw("file"), source)
    text = files[path] if files is not None and path in files else read_drawing_text(path, source)
    reading = _Reading(path, source, spacing, max_points)
    if ext == ".svg":
        points = _svg_points(text, selector, 1.0 if scale is None else scale, reading)
    else:
        points = _dxf_points(text, selector, scale, reading)
    return points - points[0]


def _selector(r, key):
    value = r.raw(key)
    if value is not None and (not isinstance(value, str) or not value):
        raise r.error(key, f"must be a non-empty name, got {value!r}")
    return value


def piece_counts(lengths, curved, spacing, max_points, source=None):
    """Pieces each segment is cut into: 1 for a straight one, ``ceil(length / spacing)`` for a curve.

    Parameters
    ----------
    lengths : array_like, shape (m,)
        Segment lengths (mm).
    curved : array_like of bool, shape (m,)
    spacing : float
        Largest distance between samples along a curve (mm).
    max_points : int
        Most samples accepted (the pieces plus the start point).
    source : str, optional
        The target file, for messages.

    Returns
    -------
    ndarray of int, shape (m,)

    Raises
    ------
    InputError
        ``drawing.spacing`` if the curves' samples would exceed ``max_points``
        (too many vertices alone are left to the point-list check).
    """
    lengths, curved = np.asarray(lengths, dtype=float), np.asarray(curved, dtype=bool)
    # A non-finite length is left at one piece; the sample check names the coordinate.
    want = np.where(np.isfinite(lengths), lengths / spacing, 1.0)
    counts = np.where(curved, np.maximum(np.ceil(want), 1.0), 1.0)
    if curved.any() and counts.sum() + 1 > max_points:
        raise InputError("drawing.spacing", f"{spacing} mm gives more than {max_points} samples; use a larger "
                         "spacing", source)
    return counts.astype(int)


# -- SVG --------------------------------------------------------------------------
def _svg_points(text, element_id, scale, reading):
    """Samples (mm) of the selected SVG shape, y flipped so up on the page is +y; shape (q, 2)."""
    from svgpathtools import Line

    shape = _svg_shape(text, element_id, reading)
    segments = list(shape)
    lengths = [_svg_call(seg.length, reading) * scale for seg in segments]
    counts = reading.counts(lengths, [not isinstance(seg, Line) for seg in segments])
    rows = [shape.start]
    for seg, n in zip(segments, counts):
        rows += [seg.point(t) for t in _svg_params(seg, n, reading)] + [seg.end]
    z = np.array(rows, dtype=complex)
    return scale * np.column_stack([z.real, -z.imag])


def _svg_params(seg, n, reading):
    """Parameters of the n - 1 interior samples of ``seg`` at equal arc length."""
    if n == 1:
        return []
    if _is_circular_arc(seg):  # the parameter of a circular arc is proportional to its angle
        return list(np.arange(1, n) / n)
    total = _svg_call(seg.length, reading)
    return [_svg_call(lambda s=s: seg.ilength(s), reading) for s in total * np.arange(1, n) / n]


def _is_circular_arc(seg):
    radius = getattr(seg, "radius", None)
    return type(seg).__name__ == "Arc" and math.isclose(radius.real, radius.imag, rel_tol=1e-12)


def _svg_shape(text, element_id, reading):
    """The one svgpathtools Path to read, with group and element transforms applied."""
    shapes = _svg_shapes(text, reading)
    chosen = shapes if element_id is None else [s for s in shapes if s.element.get("id") == element_id]
    if len(chosen) != 1:
        raise _choice_error(shapes, chosen, element_id, reading)
    _check_svg_shape(chosen[0], reading)
    return chosen[0]


def _choice_error(shapes, chosen, element_id, reading):
    """The InputError for none or several shapes to choose from."""
    listed = ", ".join(_svg_label(s.element) for s in shapes[:10]) or "none"
    if element_id is not None:
        what = f"{len(chosen)} shapes" if chosen else "no shape"
        return reading.error("drawing.id", f"holds {what} with id {element_id!r} (shapes: {listed})")
    if not shapes:
        return reading.error("drawing.file", f"holds no shape ({', '.join(SVG_OPEN)}, in the namespace "
                             'xmlns="http://www.w3.org/2000/svg")')
    return reading.error("drawing.id", f"holds {len(shapes)} shapes ({listed}); give the target's id as "
                         "drawing.id")


def _svg_shapes(text, reading):
    """Every shape of the document as svgpathtools Paths, group and element transforms applied."""
    from svgpathtools import Document

    # Own conversions for the open shapes, so that malformed coordinates raise
    # instead of being dropped; closed shapes need no geometry, they are refused.
    conversions = {"path": lambda e: e.get("d", ""), "polyline": _polyline_d, "line": _line_d,
                   **{tag: lambda e: "" for tag in SVG_CLOSED}}

    def flatten():
        return Document.from_svg_string(text).paths(path_conversions=conversions)

    return _svg_call(flatten, reading)


def _svg_call(fn, reading):
    """``fn()``, with anything the SVG library rejects or warns about raised as an InputError.

    The library skips some malformed input (an unknown transform) with a
    warning; a target must not silently lose a piece, so warnings are errors.
    """
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("error", module=r"svgpathtools")
            return fn()
    except InputError:
        raise
    except Exception as err:  # parser and geometry errors of any kind: the file is malformed
        raise reading.error("drawing.file", f"cannot read as SVG ({type(err).__name__}: {err})") from None


def _svg_label(element):
    tag = element.tag.rsplit("}", 1)[-1]
    return f"<{tag}> id={element.get('id')!r}" if element.get("id") else f"<{tag}> without id"


def _check_svg_shape(shape, reading):
    element = shape.element
    tag, label = element.tag.rsplit("}", 1)[-1], _svg_label(element)
    if tag in SVG_CLOSED or (tag == "path" and re.search(r"[zZ]", element.get("d", ""))):
        raise reading.error("drawing.file", f"{label} is closed; a target is an open path starting at the "
                            "output port")
    if len(shape) == 0:
        raise reading.error("drawing.file", f"{label} has no segments")
    if not shape.iscontinuous():
        raise reading.error("drawing.file", f"{label} has several separate pieces; a target is one continuous "
                            "stroke")


def _polyline_d(element):
    """Path data of a polyline; malformed ``points`` raise instead of being skipped."""
    points = element.get("points", "")
    numbers = _NUMBER.findall(points)
    if _NUMBER.sub("", points).strip(" \t\r\n,") or len(numbers) % 2:
        raise ValueError(f"polyline points must be pairs of numbers, got {points!r}")
    pairs = [f"{numbers[i]} {numbers[i + 1]}" for i in range(0, len(numbers), 2)]
    return "M " + " L ".join(pairs) if pairs else ""


def _line_d(element):
    x1, y1, x2, y2 = (float(element.get(k, "0")) for k in ("x1", "y1", "x2", "y2"))
    return f"M {x1!r} {y1!r} L {x2!r} {y2!r}"


# -- DXF --------------------------------------------------------------------------
def _dxf_points(text, layer, scale, reading):
    """Samples (mm) of the selected DXF entity in world x, y (z is dropped); shape (q, 2)."""
    doc = _dxf_document(text, reading)
    entity = _dxf_entity(doc, layer, reading)
    if scale is None:
        scale = _dxf_unit_scale(doc, reading)
    if entity.dxftype() == "SPLINE":
        return scale * _spline_samples(entity, scale, reading)
    vertices, bulges = _polyline_vertices(entity, reading)
    return scale * _to_world(entity, _polyline_samples(vertices, bulges, scale, reading), reading)


def _dxf_document(text, reading):
    import ezdxf

    try:
        return ezdxf.read(io.StringIO(text))
    except Exception as err:  # ezdxf raises several types for a malformed file
        raise reading.error("drawing.file", f"cannot read as DXF ({type(err).__name__}: {err})") from None


def _dxf_entity(doc, layer, reading):
    """The one LWPOLYLINE, POLYLINE (2-D or 3-D) or SPLINE of the model space (on ``layer``)."""
    found = [e for e in doc.modelspace() if e.dxftype() in DXF_TYPES and not _is_mesh(e)]
    on_layer = found if layer is None else [e for e in found if e.dxf.layer.casefold() == layer.casefold()]
    if len(on_layer) == 1:
        return on_layer[0]
    listed = ", ".join(_dxf_label(e) for e in found[:10]) or "none"
    if on_layer:
        where = f"layer {layer!r}" if layer is not None else "the model space"
        raise reading.error("drawing.layer", f"{len(on_layer)} paths in {where} ({listed}); put the target on "
                            "a layer of its own and name it with drawing.layer")
    field, where = ("drawing.layer", f" on layer {layer!r}") if layer is not None else ("drawing.file", "")
    raise reading.error(field, f"no {', '.join(DXF_TYPES)} in the model space{where} (paths: {listed}); LINE "
                        "and ARC chains are not joined, draw the target as one polyline")


def _dxf_label(entity):
    return f"{entity.dxftype()} on layer {entity.dxf.layer!r}"


def _is_mesh(entity):
    return entity.dxftype() == "POLYLINE" and not (entity.is_2d_polyline or entity.is_3d_polyline)


def _dxf_unit_scale(doc, reading):
    """mm per drawing unit from the ``$INSUNITS`` header (0 or absent: the drawing is in mm)."""
    from ezdxf import units

    code = doc.header.get("$INSUNITS", 0)
    if code in (0, units.MM):
        return 1.0
    try:
        return float(units.conversion_factor(code, units.MM))
    except (TypeError, ValueError, IndexError):
        name = units.unit_name(code) if 0 < code <= 24 else "not a unit code"
        raise reading.error("drawing.scale", f"declares $INSUNITS = {code} ({name}), which has no conversion "
                            "to mm; give scale (mm per drawing unit)") from None


def _polyline_vertices(entity, reading):
    """Vertices in the entity's own coordinates, shape (m, 2), and the bulge of each, shape (m,)."""
    if entity.dxftype() == "LWPOLYLINE":
        closed = entity.closed
        rows = [(x, y, b) for x, y, b in entity.get_points("xyb")]
    else:
        if entity.dxf.flags & 6:  # curve-fit (2) or spline-fit (4): the vertices are not the drawn shape
            raise reading.error("drawing.file", f"{_dxf_label(entity)} is curve- or spline-fitted; convert it "
                                "to a plain polyline or a SPLINE")
        closed = entity.is_closed
        rows = [(v.dxf.location.x, v.dxf.location.y, v.dxf.bulge) for v in entity.vertices]
    if closed:
        raise reading.error("drawing.file", f"{_dxf_label(entity)} is closed; a target is an open path starting "
                            "at the output port")
    rows = np.array(rows, dtype=float).reshape(-1, 3)
    return rows[:, :2], rows[:, 2]


def _polyline_samples(vertices, bulges, scale, reading):
    """Every vertex, plus samples at equal arc length along each bulge arc; shape (q, 2), drawing units.

    Parameters
    ----------
    vertices : ndarray, shape (m, 2)
        Polyline vertices (drawing units).
    bulges : ndarray, shape (m,)
        Bulge of the segment starting at each vertex: tan(included angle / 4),
        positive counter-clockwise, 0 straight.
    scale : float
        mm per drawing unit (the spacing is in mm).
    reading : _Reading
    """
    if len(vertices) < 2:
        return vertices
    p0, p1, b = vertices[:-1], vertices[1:], bulges[:-1]
    angle = 4.0 * np.arctan(b)  # signed included angle of each segment (rad)
    chord = np.hypot(*(p1 - p0).T)
    with np.errstate(divide="ignore", invalid="ignore"):
        arc = np.where(b != 0, chord * np.abs(angle) / (2.0 * np.abs(np.sin(angle / 2.0))), chord)
    counts = reading.counts(arc * scale, b != 0)
    rows = [vertices[:1]]
    for a, c, beta, n in zip(p0, p1, angle, counts):
        rows += [_bulge_arc(a, c, beta, n), c[None, :]]
    return np.vstack(rows)


def _bulge_arc(p0, p1, angle, n):
    """The n - 1 interior points of the circular arc from p0 to p1 turning by ``angle`` (rad); shape (n-1, 2)."""
    if n == 1:
        return np.empty((0, 2))
    half = 0.5 * (p1 - p0)
    normal = np.array([-half[1], half[0]])  # chord half-vector turned +90 deg
    centre = p0 + half + normal / math.tan(angle / 2.0)  # on the left of the chord for a counter-clockwise arc
    phi = angle * np.arange(1, n) / n
    r = p0 - centre
    cos, sin = np.cos(phi), np.sin(phi)
    return centre + np.column_stack([cos * r[0] - sin * r[1], sin * r[0] + cos * r[1]])


def _to_world(entity, points, reading):
    """World x, y of points given in the entity's coordinate system; shape (q, 2).

    A LWPOLYLINE and a 2-D POLYLINE lie in the plane of their extrusion
    vector; only the x-y plane (extrusion +-z, seen from either side) is a
    drawing of the target.
    """
    if entity.dxftype() == "POLYLINE" and entity.is_3d_polyline:
        return points  # already world coordinates
    ez = np.array(entity.dxf.extrusion, dtype=float)
    norm = np.linalg.norm(ez)
    if not norm > 0 or abs(abs(ez[2]) - norm) > 1e-12 * norm:
        raise reading.error("drawing.file", f"{_dxf_label(entity)} does not lie in the x-y plane (extrusion "
                            f"{tuple(float(v) for v in ez)})")
    return _xy(entity.ocs().points_to_wcs([(x, y, 0.0) for x, y in points]))


def _spline_samples(entity, scale, reading):
    """A SPLINE sampled at equal arc length, both ends exact; shape (q, 2), drawing units.

    ``scale`` is mm per drawing unit (the spacing is in mm).
    """
    if entity.closed:
        raise reading.error("drawing.file", f"{_dxf_label(entity)} is closed; a target is an open path starting "
                            "at the output port")
    try:
        curve = entity.construction_tool()
    except Exception as err:  # ezdxf refuses inconsistent control points, knots or fit points
        raise reading.error("drawing.file", f"{_dxf_label(entity)} cannot be evaluated ({err})") from None
    t, s, ends = _dense_curve(curve, 64)
    n = int(reading.counts([s[-1] * scale], [True])[0])
    if n > 64:
        t, s, ends = _dense_curve(curve, n)
    inner = np.interp(s[-1] * np.arange(1, n) / n, s, t)  # parameters at equal arc length
    return np.vstack([ends[:1], _xy(curve.points(inner)), ends[1:]])


def _dense_curve(curve, n):
    """Parameters, cumulative chord length and the two end points of a dense polyline of ``curve``.

    :data:`SPLINE_OVERSAMPLING` chords per sample keep the chord error of the
    arc length far below the spacing.
    """
    t = np.linspace(0.0, curve.max_t, 1 + SPLINE_OVERSAMPLING * n)
    dense = _xy(curve.points(t))
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    return t, s, dense[[0, -1]]


def _xy(vectors):
    """x, y of ezdxf vectors as an array of shape (k, 2)."""
    return np.array([(v.x, v.y) for v in vectors], dtype=float).reshape(-1, 2)
