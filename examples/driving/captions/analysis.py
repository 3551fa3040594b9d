"""Which words a caption model gets wrong: its justifications read back through the grammar.

On the synthetic world every reference justification is one phrasing of a reason with its subject's
paint and side filled in (`.grammar`). A generated justification that is one of those phrasings can be
read back the same way, and compared with the reference part by part: did the model give the right
reason, the right paint, the right side? BLEU and CIDEr blur these together; this tells which part of
a justification the decision features, or the scene features, carry.

`probe_accuracies` asks the features themselves: can a linear probe read the reason, the paint or the
side from a frozen feature of a segment's attended frames? A part no probe can read is not there for a
caption model to say.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from .data import CaptionSegments
from .grammar import JUSTIFICATIONS

__all__ = [
    "PROBED",
    "Reading",
    "part_accuracies",
    "probe_accuracies",
    "read_justification",
    "segment_vectors",
]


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


PROBED = ("reason", "color", "side")


def segment_vectors(per_frame: np.ndarray, segments: CaptionSegments) -> np.ndarray:
    """One vector per segment from a per-frame feature ``(n, d)``: its mean over the attended slots and
    the change from their first half to their second (where a crossing road user moves), ``(m, 2 d)``."""
    slots, mask = per_frame[segments.slots], segments.mask[..., None]  # (m, s, d), (m, s, 1)
    half = slots.shape[1] // 2

    def mean(part: slice) -> np.ndarray:
        return (slots[:, part] * mask[:, part]).sum(1) / np.maximum(mask[:, part].sum(1), 1.0)

    return np.concatenate([mean(slice(None)), mean(slice(half, None)) - mean(slice(None, half))], axis=1)


def probe_accuracies(
    train_features: np.ndarray,
    train_segments: CaptionSegments,
    test_features: np.ndarray,
    test_segments: CaptionSegments,
) -> dict[str, tuple[float, float]]:
    """How much of each part of a justification a frozen feature holds: for the reason, the paint and
    the side (`PROBED`), the test accuracy (%) of a logistic-regression probe trained on the training
    segments' `segment_vectors`, and the accuracy of always answering the training split's most common
    value. Each over the segments whose reference names that part."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    train_x, test_x = (
        segment_vectors(train_features, train_segments),
        segment_vectors(test_features, test_segments),
    )
    result = {}
    for part in PROBED:
        train_y, test_y = (
            np.array(getattr(s, f"{part}s"), dtype=object) for s in (train_segments, test_segments)
        )
        train_kept = np.array([y is not None for y in train_y])
        test_kept = np.array([y is not None for y in test_y])
        if not train_kept.any() or not test_kept.any() or len(set(train_y[train_kept])) < 2:
            result[part] = (float("nan"), float("nan"))
            continue
        probe = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
        probe.fit(train_x[train_kept], train_y[train_kept].astype(str))
        predicted = probe.predict(test_x[test_kept])
        values, counts = np.unique(train_y[train_kept].astype(str), return_counts=True)
        majority = values[counts.argmax()]
        truth = test_y[test_kept].astype(str)
        result[part] = (100.0 * float((predicted == truth).mean()), 100.0 * float((truth == majority).mean()))
    return result
