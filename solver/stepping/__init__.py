"""Load stepping: the one increment loop ``loop.step_loads``, the strategies that solve an
increment (``loop.NewtonOnly``, ``contact_stepping.ContactStepping``) and the turn control
that refines increments where the traced path turns (``resolution``).

Imports only the layers below: :mod:`solver.inputs` to :mod:`solver.contact`.
"""
