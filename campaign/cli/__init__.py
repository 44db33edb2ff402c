"""``ccm-campaign`` entry point: dispatches to one module per subcommand.

``ccm-campaign CONFIG.yaml [options]`` is short for ``ccm-campaign run CONFIG.yaml``.
Every subcommand module exposes ``main(argv=None) -> int``; tests call it directly.
"""

from __future__ import annotations

import importlib
import sys

#: subcommand -> module under ``campaign.cli`` that implements it
SUBCOMMANDS = {
    "run": "run",
    "validate": "validate",
    "evaluate": "evaluate",
    "bench": "bench",
    "report": "report",
    "repair": "repair",
    "accuracy": "accuracy",
    "stress": "stress",
    "export": "export",
    "mpi-info": "mpi_info",
}

USAGE = (
    "usage: ccm-campaign CONFIG.yaml [options]      run a design campaign\n"
    "       ccm-campaign SUBCOMMAND [options]       one of: " + ", ".join(SUBCOMMANDS) + "\n"
    "       ccm-campaign SUBCOMMAND --help          options of a subcommand"
)


def main(argv=None):
    """Dispatch ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    name = argv[0]
    if name in SUBCOMMANDS:
        module, rest = SUBCOMMANDS[name], argv[1:]
    elif name.endswith((".yaml", ".yml")) or not name.startswith("-"):
        module, rest = SUBCOMMANDS["run"], argv
    else:
        print(f"ccm-campaign: unknown option {name!r}\n{USAGE}", file=sys.stderr)
        return 2
    try:
        impl = importlib.import_module(f"campaign.cli.{module}")
    except ModuleNotFoundError as err:
        if err.name != f"campaign.cli.{module}":
            raise
        print(f"ccm-campaign: subcommand {name!r} is not available in this build", file=sys.stderr)
        return 2
    try:
        return impl.main(rest)
    except BrokenPipeError:  # output piped into `head` and closed: not an error
        sys.stderr.close()
        return 0

