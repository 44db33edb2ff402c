"""Input errors shared by the scene, design and campaign readers."""


class InputError(ValueError):
    """A user-supplied file or value is invalid.

    The message always names the offending field (dotted path) and, when known,
    the file, so that a command-line front end can print it as one line and exit
    with code 2.

    Parameters
    ----------
    field : str
        Dotted path of the offending key, e.g. ``"material.E"`` or ``"masks[3]"``.
    problem : str
        What is wrong with it, e.g. ``"must be a positive number, got -1"``.
    source : str, optional
        The file the value came from.
    """

    def __init__(self, field, problem, source=None):
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}")
