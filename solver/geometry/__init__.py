"""The discretised continuum: masks and smoothing, MVC shape functions on concave
hexagons, triangle quadrature and the element geometry built from them.

Imports only :mod:`solver.inputs`.
"""
