"""Argument parsing shared by the subcommand modules."""

from __future__ import annotations

import os

#: The project folder (holds ``configs/``): the default scene and targets of the studies.
PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def parse(parser, argv):
    """Parse ``argv`` without letting argparse exit the process.

    Returns
    -------
    args : argparse.Namespace or None
    code : int or None
        The exit code argparse asked for (0 after ``--help``, 2 for a usage error),
        or None when parsing succeeded.
    """
    try:
        return parser.parse_args(argv), None
    except SystemExit as stop:
        return None, int(stop.code or 0)
