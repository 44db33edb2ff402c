"""Safe YAML reading with one-line error messages."""

from __future__ import annotations

import os

import yaml

from .errors import InputError

#: Largest input file accepted (bytes); larger files are refused before parsing.
MAX_FILE_BYTES = 16 * 1024 * 1024


def load_yaml_file(path):
    """Parse a YAML file with ``yaml.safe_load``.

    Raises
    ------
    InputError
        If the file is missing, too large, not UTF-8 text, or not valid YAML.
    """
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except OSError as err:
        raise InputError("file", f"cannot read ({err.strerror})", path) from None
    if size > MAX_FILE_BYTES:
        raise InputError("file", f"too large ({size} bytes > {MAX_FILE_BYTES})", path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("file", "is not UTF-8 text", path) from None
    except OSError as err:
        raise InputError("file", f"cannot read ({err.strerror})", path) from None
    return parse_yaml_text(text, path)


def parse_yaml_text(text, source=None):
    """Parse YAML text; any parser error becomes an :class:`InputError`."""
    if "\x00" in text:
        raise InputError("file", "contains binary data", source)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "document"
        problem = getattr(err, "problem", None) or "invalid YAML"
        raise InputError(where, f"invalid YAML ({problem})", source) from None
    except RecursionError:
        raise InputError("document", "invalid YAML (nested too deeply)", source) from None
    if data is None:
        raise InputError("file", "is empty", source)
    return data
