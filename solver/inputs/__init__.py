"""Inputs and outputs of one analysis: the lowest layer of the solver.

YAML reading (``yamlio``) and field checks (``schema``, ``errors``), the hexagonal grid
(``honeycomb``), the measured fidelity presets, the :class:`~solver.inputs.scene.Scene`
and :class:`~solver.inputs.design.Design` readers, and the
:class:`~solver.inputs.result.Result` with its status taxonomy. Imports no other layer.
"""
