"""Write a mesh and its displacement history as a VTK UnstructuredGrid (.vtu) file."""

from __future__ import annotations

import numpy as np

VTK_POLYGON = 7


def write_vtu(path, nodes, cells, displacements, load_factors):
    """Write the reference mesh with one displacement array per converged level.

    Parameters
    ----------
    path : str
    nodes : ndarray, shape (p, 2)   reference positions (mm)
    cells : ndarray of int, shape (c, 6)
    displacements : ndarray, shape (n, p, 2)   (mm)
    load_factors : ndarray, shape (n,)
    """
    p, c = len(nodes), len(cells)
    points = np.column_stack([nodes, np.zeros(p)])
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{p}" NumberOfCells="{c}">',
        "<PointData>",
    ]
    for k, (u, factor) in enumerate(zip(displacements, load_factors)):
        vec = np.column_stack([u, np.zeros(p)])
        lines.append(
            f'<DataArray type="Float64" Name="displacement_{k:03d}_load_{factor:.6f}" '
            f'NumberOfComponents="3" format="ascii">'
        )
        lines.append(_numbers(vec))
        lines.append("</DataArray>")
    lines += ["</PointData>", "<Points>", '<DataArray type="Float64" NumberOfComponents="3" format="ascii">']
    lines += [_numbers(points), "</DataArray>", "</Points>", "<Cells>"]
    lines += ['<DataArray type="Int64" Name="connectivity" format="ascii">', _numbers(cells, "%d"), "</DataArray>"]
    offsets = np.arange(1, c + 1) * cells.shape[1]
    lines += ['<DataArray type="Int64" Name="offsets" format="ascii">', _numbers(offsets, "%d"), "</DataArray>"]
    types = np.full(c, VTK_POLYGON)
    lines += ['<DataArray type="UInt8" Name="types" format="ascii">', _numbers(types, "%d"), "</DataArray>"]
    lines += ["</Cells>", "</Piece>", "</UnstructuredGrid>", "</VTKFile>"]
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")


def _numbers(array, fmt="%.10g"):
    flat = np.asarray(array).ravel()
    return " ".join(fmt % v for v in flat)
