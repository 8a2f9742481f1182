"""Exceptions that the command line turns into one-line messages.

* :class:`ParameterError` is a usage error (exit status 2): a value outside a model's validity range,
  an inconsistent set of options. It names the parameter, so the CLI can name the option.
* :class:`SkytoolError` is failed work (exit status 1): an unreadable, foreign or truncated file, a
  write that did not succeed.
"""

from __future__ import annotations

import math


class SkytoolError(Exception):
    """Work that failed; the message is one line and names the file or the step."""


class ArtefactError(SkytoolError):
    """A file that is missing, unreadable, truncated, foreign, or of the wrong kind or version."""


class ParameterError(ValueError):
    """A parameter outside its valid range or otherwise unusable.

    Parameters
    ----------
    param
        The parameter's name as the library knows it (``"turbidity"``); the CLI maps it to its option.
    message
        What was expected, for example ``"must be in [1, 10], got 12"``.
    """

    def __init__(self, param: str, message: str) -> None:
        super().__init__(f"{param} {message}")
        self.param = param
        self.message = message


def check_range(param: str, value: float, low: float, high: float, model: str = "") -> float:
    """Return ``float(value)`` if it is finite and within ``[low, high]``, else raise ParameterError."""
    v = float(value)
    where = f" for {model}" if model else ""
    if not (low <= v <= high):  # also false for NaN
        raise ParameterError(param, f"must be in [{low:g}, {high:g}]{where}, got {number(v)}")
    return v


def number(v: float) -> str:
    """``v`` as a user typed it: every digit that tells it from its neighbours (90.0000001 stays so,
    90.0 is 90), and nan or inf as such."""
    return str(int(v)) if math.isfinite(v) and v == int(v) and abs(v) < 1e16 else repr(float(v))
