"""Large-deformation analysis of contact-aided compliant mechanisms on a honeycomb.

Public API: :class:`Scene`, :class:`Design`, :func:`analyze`, :class:`Result`, :class:`Status`.
The numerical core imports no I/O beyond YAML parsing of its own inputs, no MPI, HDF5
or plotting.
"""

from .analysis import analyze
from .inputs.design import Design
from .inputs.errors import InputError
from .inputs.result import ContactLevel, Result, Status
from .inputs.scene import Scene

__all__ = ["Scene", "Design", "analyze", "Result", "Status", "ContactLevel", "InputError"]
