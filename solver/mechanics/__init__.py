"""The elastic problem of one load level: materials, element forces and tangents (numba
kernels in ``_kernels``, NumPy twins in ``assembly``), sparse solves and Newton on one
increment.

Imports only the layers below: :mod:`solver.inputs`, :mod:`solver.geometry`.
"""
