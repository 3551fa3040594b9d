"""The one error type of `fusionlib.interop`."""

from __future__ import annotations

__all__ = ["InteropError"]


class InteropError(ValueError):
    """An options dict or state dict that cannot be moved between layouts without changing the model.

    The message names the option or the state-dict key, what was expected and what was received. It is
    a ``ValueError``, so code that already catches those keeps working.
    """
