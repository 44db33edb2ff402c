"""Tiny helpers for strict validation of parsed YAML mappings.

Every check raises :class:`~solver.inputs.errors.InputError` naming the dotted field.
"""

from __future__ import annotations

import math

from .errors import InputError


class Reader:
    """Validated access to one mapping of a YAML document.

    Parameters
    ----------
    data : object
        The parsed value (must be a mapping, else an error names ``prefix``).
    prefix : str
        Dotted path of this mapping in the document ("" for the root).
    source : str, optional
        File name for messages.
    allowed : iterable of str
        Every key that may appear; any other key is an error.
    """

    def __init__(self, data, prefix, source, allowed):
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(prefix or "document", f"must be a mapping, got {type(data).__name__}", source)
        unknown = sorted(str(key) for key in data if key not in allowed)
        if unknown:
            raise InputError(
                self._join(prefix, unknown[0]),
                f"unknown key (allowed: {', '.join(sorted(allowed))})",
                source,
            )
        self.data, self.prefix, self.source = data, prefix, source

    @staticmethod
    def _join(prefix, key):
        return f"{prefix}.{key}" if prefix else str(key)

    def field(self, key):
        return self._join(self.prefix, key)

    def error(self, key, problem):
        return InputError(self.field(key), problem, self.source)

    def has(self, key):
        return key in self.data

    def raw(self, key, default=None):
        return self.data.get(key, default)

    def number(self, key, default=None, low=None, high=None, low_open=False, integer=False):
        """A finite number in [low, high] (``low_open`` makes the lower bound strict)."""
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        kind = "an integer" if integer else "a number"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be {kind}, got {value!r}")
        if integer and not float(value).is_integer():
            raise self.error(key, f"must be {kind}, got {value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value!r}")
        if low is not None and (value <= low if low_open else value < low):
            raise self.error(key, f"must be {'>' if low_open else '>='} {low}, got {value!r}")
        if high is not None and value > high:
            raise self.error(key, f"must be <= {high}, got {value!r}")
        return int(value) if integer else float(value)

    def integer(self, key, default=None, low=None, high=None):
        return self.number(key, default, low, high, integer=True)

    def boolean(self, key, default=None):
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def choice(self, key, options, default=None):
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if isinstance(value, bool) and "on" in options and "off" in options:
            value = "on" if value else "off"  # YAML 1.1 reads bare on/off as booleans
        if value not in options:
            raise self.error(key, f"must be one of {', '.join(map(str, options))}, got {value!r}")
        return value

    def vector(self, key, length, default=None, nonzero=False):
        """A list of ``length`` finite numbers."""
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return tuple(default)
        value = self.data[key]
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise self.error(key, f"must be a list of {length} numbers, got {value!r}")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.error(key, f"must hold finite numbers, got {value!r}")
        if nonzero and not any(value):
            raise self.error(key, "must not be the zero vector")
        return tuple(float(v) for v in value)

    def sub(self, key, allowed):
        return Reader(self.data.get(key), self.field(key), self.source, allowed)

    def items(self, key, max_items=10_000):
        """The list at ``key`` (missing -> empty) with each item's dotted prefix."""
        value = self.data.get(key)
        if value is None:
            return []
        if not isinstance(value, list):
            raise self.error(key, f"must be a list, got {type(value).__name__}")
        if len(value) > max_items:
            raise self.error(key, f"too many entries ({len(value)} > {max_items})")
        return [(item, f"{self.field(key)}[{i}]") for i, item in enumerate(value)]
