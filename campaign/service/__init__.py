"""The campaign service: configuration, evaluation, scheduling, transports (serial,
process pool, MPI), the HDF5 results store, progress display and the digest.

The only package that imports MPI or HDF5 (h5py) for writing.
"""
