"""Warnings that point at the user's line, not at fusionlib's.

Python shows a warning at the frame ``stacklevel`` names: a fixed ``stacklevel`` is right for one call
path (``fl.MLB(...)``) and wrong for another (``fl.create(...)``, a subclass, interop), which then points
into fusionlib. The level is counted instead, past every frame of the package.

Deprecations are ``FutureWarning``s, as in timm, torchmetrics and Hugging Face: the default filters
show a ``DeprecationWarning`` only where the warned-at frame is in ``__main__``, so one raised at a line
of the user's own package (their model's module) printed nothing.
"""

from __future__ import annotations

import os
import sys
import warnings

__all__ = ["REMOVED_IN", "deprecated", "warn_at_user_code"]

REMOVED_IN = "0.4"
"""The release that removes what this one deprecates: a former name keeps working, with a warning, for
two minor releases (CHANGELOG.md, "Deprecation policy")."""

_PACKAGE = os.path.dirname(os.path.abspath(__file__))


def warn_at_user_code(message: str, category: type[Warning]) -> None:
    """``warnings.warn`` at the first frame outside the fusionlib package (the caller's own code)."""
    level = 2  # 1 is this function; 2 its caller
    frame = sys._getframe(1)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE + os.sep):
        frame = frame.f_back  # type: ignore[assignment]
        level += 1
    warnings.warn(message, category, stacklevel=level)


def deprecated(message: str) -> None:
    """A ``FutureWarning`` at the user's line, saying which release removes what it warns about."""
    warn_at_user_code(
        f"{message} (deprecated in fusionlib 0.2, removed in {REMOVED_IN}; CHANGELOG.md has the policy)",
        FutureWarning,
    )
