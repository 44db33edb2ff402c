"""The search: objective, targets, design space, mutation, the ask/tell chain and its stopping rules.

Pure computation: no file output, no clock, no MPI, no HDF5, no plotting. Targets and
design files are read through :mod:`solver.inputs.yamlio` like the solver's own inputs.
"""
