"""The displacement history as a ParaView time series: a ``.pvd`` collection of ``.vtu`` files.

One ``.vtu`` per converged load level, written by meshio: the reference mesh (nodes in
mm, z = 0), its polygon cells and the point array ``displacement`` (mm, z = 0, so that
ParaView's "Warp By Vector" shows the deformed part). The ``.pvd`` is ParaView's index
of them, one ``DataSet``
per level with the load factor as its time: opening it and pressing play runs through
the deformation. (meshio's XDMF time series cannot hold polygon cells, which is why the
series is a ``.pvd`` collection; the index is written with ElementTree.)

Layout: ``OUT.pvd`` and ``OUT/level_000.vtu`` ... beside it (paths in the ``.pvd`` are
relative, so the pair can be moved together).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np

#: Suffix of the collection file.
PVD = ".pvd"


def level_directory(pvd_path):
    """Folder of the per-level ``.vtu`` files of the collection ``pvd_path``."""
    return os.path.splitext(pvd_path)[0]


def write_vtu_series(pvd_path, nodes, cells, displacements, load_factors):
    """Write one ``.vtu`` per level and the ``.pvd`` collection that plays them in order.

    Parameters
    ----------
    pvd_path : str
        Collection file, ending in ``.pvd``.
    nodes : ndarray, shape (p, 2)
        Reference positions (mm).
    cells : ndarray of int, shape (c, v)
        Counter-clockwise node indices of each cell.
    displacements : ndarray, shape (n, p, 2)
        Displacement (mm) at each converged level.
    load_factors : ndarray, shape (n,)
        Increasing load fractions (-), the time of each level.

    Returns
    -------
    list of str
        The ``.vtu`` files written, one per level.
    """
    import meshio

    if not pvd_path.endswith(PVD):
        raise ValueError(f"a ParaView collection must end in {PVD}: {pvd_path}")
    nodes = np.asarray(nodes, dtype=float)
    points = np.column_stack([nodes, np.zeros(len(nodes))])
    polygons = [("polygon", np.asarray(cells, dtype=np.int64))]
    folder = level_directory(pvd_path)
    os.makedirs(folder, exist_ok=True)
    collection = ET.Element("Collection")
    written = []
    for k, (u, factor) in enumerate(zip(np.asarray(displacements, dtype=float), load_factors)):
        name = os.path.join(folder, f"level_{k:03d}.vtu")
        mesh = meshio.Mesh(points, polygons, point_data={"displacement": np.column_stack([u, np.zeros(len(u))])})
        meshio.write(name, mesh, file_format="vtu")
        relative = os.path.relpath(name, os.path.dirname(os.path.abspath(pvd_path)))
        ET.SubElement(collection, "DataSet", timestep=repr(float(factor)), part="0", file=relative)
        written.append(name)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    root.append(collection)
    ET.ElementTree(root).write(pvd_path, encoding="utf-8", xml_declaration=True)
    return written

