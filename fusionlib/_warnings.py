"""Warnings that point at the user's line, not at fusionlib's.

Python shows a warning at the frame ``stacklevel`` names, and the default filters show a
``DeprecationWarning`` only where that frame is in ``__main__``: a fixed ``stacklevel`` is right for one
call path (``fl.MLB(...)``) and wrong for another (``fl.create(...)``, a subclass, interop), which then
points into fusionlib and is hidden. The level is counted instead, past every frame of the package.
"""

from __future__ import annotations

import os
import sys
import warnings

__all__ = ["warn_at_user_code"]

_PACKAGE = os.path.dirname(os.path.abspath(__file__))


def warn_at_user_code(message: str, category: type[Warning]) -> None:
    """``warnings.warn`` at the first frame outside the fusionlib package (the caller's own code)."""
    level = 2  # 1 is this function; 2 its caller
    frame = sys._getframe(1)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE + os.sep):
        frame = frame.f_back  # type: ignore[assignment]
        level += 1
    warnings.warn(message, category, stacklevel=level)
