"""The core's errors, structured so that callers never parse message text (no equation of the paper).

- :class:`ParameterError`: a parameter (a gain, a limit, a vehicle or trajectory value) is not
  allowed. It carries the parameter's ``key`` (as the configuration spells it, e.g. ``kp`` or
  ``limits.tilt_max_deg``), what is ``allowed`` and what it ``got``, so that the configuration
  loader can name the file and the key without reading the message.
- :class:`NonFiniteError`: a run-time input (a state, a reference, a ``dt_s``) is NaN or infinite.
  The flight service maps it to its NON_FINITE failsafe by type.

Both are ``ValueError`` subclasses, so code that catches ``ValueError`` keeps working.
"""
from __future__ import annotations

from typing import Any


class ParameterError(ValueError):
    """A parameter outside what is allowed: ``key``, ``allowed`` and ``got`` say which and why."""

    def __init__(self, key: str, allowed: str, got: Any):
        self.key = key
        self.allowed = allowed
        self.got = got
        super().__init__(f"{key}: {allowed}, got {got!r}")


class NonFiniteError(ValueError):
    """A run-time input that is NaN or infinite: ``what`` names it, ``got`` is what came."""

    def __init__(self, what: str, got: Any, message: str | None = None):
        self.what = what
        self.got = got
        super().__init__(message if message is not None else f"{what} must be finite, got {got!r}")

    @classmethod
    def overflow(cls, message: str) -> "NonFiniteError":
        """A result that overflowed to a non-finite value for finite inputs (``message`` says which)."""
        return cls("output", None, message)
