"""The captioned segments of a split and the tensors a caption model reads for them.

As the official BDD-X loader (``datasets/bdd_caption.py``) does: the frames of interest of a segment
run from one second before it to one second after it; with more than 20 of them, 20 are taken equally
spaced; with fewer, the slots are left-padded and masked out. A slot holds the frozen driver's pooled
activations at that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..data.samples import SPLITS, DrivingData
from .driver import DriverFeatures
from .segments import Segment, cut_drive
from .vocabulary import Vocabulary

__all__ = [
    "SLOTS",
    "CaptionInputs",
    "CaptionSegments",
    "attended_slots",
    "caption_inputs",
    "caption_segments",
]

SLOTS = 20


def attended_slots(
    start: int, stop: int, first: int, end: int, fps: float, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices ``(SLOTS,)`` attended for frames ``[start, stop)`` of a drive spanning ``[first, end)``,
    and their mask (0 for the left padding). ``stride`` keeps every ``stride``-th frame of the window (BDD-X:
    5, for 2 Hz out of 10)."""
    margin = round(fps)
    frames = np.arange(max(start - margin, first), min(stop + margin, end), stride)
    if len(frames) >= SLOTS:
        picked = frames[np.linspace(0, len(frames), SLOTS, endpoint=False).astype(np.int64)]
        return picked, np.ones(SLOTS, np.float32)
    padding = SLOTS - len(frames)
    indices = np.concatenate([np.full(padding, frames[0]), frames])
    return indices, np.concatenate([np.zeros(padding, np.float32), np.ones(len(frames), np.float32)])


@dataclass(frozen=True)
class CaptionSegments:
    """Every captioned segment of a split: where it is, what it says, and the slots it attends."""

    drive: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    slots: np.ndarray
    mask: np.ndarray
    actions: tuple[str, ...]
    justifications: tuple[str, ...]
    reasons: tuple[str, ...] = ()
    """Each segment's reason (`.grammar.JUSTIFICATIONS`' keys), with the paint and side its justification
    names (None where it names none): on the synthetic world only, for `.analysis`."""
    colors: tuple[str | None, ...] = ()
    sides: tuple[str | None, ...] = ()

    def __len__(self) -> int:
        return len(self.drive)


def caption_segments(data: DrivingData, fps: float, seed: int, split: str) -> CaptionSegments:
    """Cut every drive of ``data`` into segments; the wording is drawn from ``(seed, split, drive)``."""
    rows: list[tuple[int, int, Segment]] = []
    slots, masks = [], []
    for drive in range(data.num_drives):
        frames = data.drive(drive)
        offset, end = int(frames[0]), int(frames[-1]) + 1
        rng = np.random.default_rng([seed, SPLITS.index(split), drive, 7])
        subjects = (
            (data.subject_colors[frames], data.subject_sides[frames])
            if data.subject_colors is not None and data.subject_sides is not None
            else (None, None)
        )
        for segment in cut_drive(
            data.causes[frames], data.blinkers[frames], data.speeds[frames], data.headings[frames], fps, rng,
            *subjects,
        ):  # fmt: skip
            rows.append((drive, offset, segment))
            slot, mask = attended_slots(offset + segment.start, offset + segment.stop, offset, end, fps)
            slots.append(slot)
            masks.append(mask)
    return CaptionSegments(
        drive=np.array([d for d, _, _ in rows], np.int64),
        start=np.array([offset + s.start for _, offset, s in rows], np.int64),
        stop=np.array([offset + s.stop for _, offset, s in rows], np.int64),
        slots=np.stack(slots),
        mask=np.stack(masks),
        actions=tuple(s.action_text for _, _, s in rows),
        justifications=tuple(s.justification for _, _, s in rows),
        reasons=tuple(s.reason for _, _, s in rows),
        colors=tuple(s.color for _, _, s in rows),
        sides=tuple(s.side for _, _, s in rows),
    )


@dataclass(frozen=True)
class CaptionInputs:
    """Tensors of a split's segments: ``layer``/``decision`` ``(m, SLOTS, d)`` (zero where masked),
    ``mask (m, SLOTS)``, ``tokens (m, TOKENS)``."""

    layer: torch.Tensor
    decision: torch.Tensor
    mask: torch.Tensor
    tokens: torch.Tensor

    def __len__(self) -> int:
        return len(self.tokens)

    def take(self, indices: np.ndarray) -> CaptionInputs:
        index = torch.from_numpy(indices)
        return CaptionInputs(self.layer[index], self.decision[index], self.mask[index], self.tokens[index])


def caption_inputs(
    segments: CaptionSegments, features: DriverFeatures, vocabulary: Vocabulary, layer: str
) -> CaptionInputs:
    mask = segments.mask[..., None]
    return CaptionInputs(
        layer=torch.from_numpy(features.layers[layer][segments.slots] * mask),
        decision=torch.from_numpy(features.layers["output"][segments.slots] * mask),
        mask=torch.from_numpy(segments.mask),
        tokens=torch.from_numpy(np.stack([vocabulary.encode(text) for text in segments.justifications])),
    )
