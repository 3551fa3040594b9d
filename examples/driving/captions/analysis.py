"""Which words a caption model gets wrong: its justifications read back through the grammar.

On the synthetic world every reference justification is one phrasing of a reason with its subject's
paint and side filled in (`.grammar`). A generated justification that is one of those phrasings can be
read back the same way, and compared with the reference part by part: did the model give the right
reason, the right paint, the right side? BLEU and CIDEr blur these together; this tells which part of
a justification the decision features, or the scene features, carry.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

from .grammar import JUSTIFICATIONS

__all__ = ["Reading", "part_accuracies", "read_justification"]


@dataclass(frozen=True)
class Reading:
    """A justification read back: its reason, and the paint and side it names (None where it names none)."""

    reason: str
    color: str | None = None
    side: str | None = None


@cache
def _patterns() -> tuple[tuple[re.Pattern[str], str], ...]:
    slots = {"color": r"(?P<color>[a-z]+)", "side": r"(?P<side>left|right)"}
    patterns = []
    for reason, phrasings in JUSTIFICATIONS.items():
        for phrasing in phrasings:
            pieces = re.split(r"\{(color|side)\}", phrasing)
            body = "".join(slots[p] if index % 2 else re.escape(p) for index, p in enumerate(pieces))
            patterns.append((re.compile(body), reason))
    return tuple(patterns)


def read_justification(sentence: str) -> Reading | None:
    """The reason, paint and side of ``sentence`` if it is one of the grammar's phrasings, else None."""
    for pattern, reason in _patterns():
        match = pattern.fullmatch(sentence.strip())
        if match is not None:
            found = match.groupdict()
            return Reading(reason, found.get("color"), found.get("side"))
    return None


def part_accuracies(
    reasons: Sequence[str],
    colors: Sequence[str | None],
    sides: Sequence[str | None],
    hypotheses: Sequence[str],
) -> dict[str, float]:
    """Percentages over the segments: hypotheses that read back at all (``grammatical``), with the
    reference's reason (``reason``), and, over the segments whose reference names one, with its paint
    (``color``) and its side (``side``); NaN where no reference names that part."""
    if not len(reasons) == len(colors) == len(sides) == len(hypotheses):
        raise ValueError(
            f"part_accuracies: {len(reasons)} reasons, {len(colors)} colours, {len(sides)} sides and "
            f"{len(hypotheses)} hypotheses; expected one of each per segment"
        )
    readings = [read_justification(text) for text in hypotheses]
    result = {
        "grammatical": _percent([r is not None for r in readings]),
        "reason": _percent([r is not None and r.reason == want for r, want in zip(readings, reasons)]),
    }
    for part, wanted in (("color", colors), ("side", sides)):
        hits = [
            r is not None and getattr(r, part) == want
            for r, want in zip(readings, wanted)
            if want is not None
        ]
        result[part] = _percent(hits)
    return result


def _percent(hits: Sequence[bool]) -> float:
    return 100.0 * sum(hits) / len(hits) if hits else float("nan")
