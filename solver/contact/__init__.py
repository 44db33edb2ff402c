"""The contact terms Newton adds to the elastic problem: the boundary against rigid discs
(``discs``, numba kernels in ``_disc_kernels``) and the boundary against itself
(``self_contact``, numba kernels in ``_self_contact_kernels``); broad phase, gaps and
augmented-Lagrangian forces and tangents with Coulomb friction.

Imports only the layers below: :mod:`solver.inputs`, :mod:`solver.geometry`,
:mod:`solver.mechanics`.
"""
