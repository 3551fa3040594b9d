"""The task's data: regions, questions, answers and the index of the region each question is about.

Axis legend: ``B`` questions, ``R`` regions (padded to ``MAX_REGIONS``), ``W`` words (padded to
``MAX_WORDS``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

COLOURS, SHAPES, FILLERS = 6, 8, 10
MAX_REGIONS, MAX_WORDS = 8, 7
REGION_DIM, WORD_DIM = 24, 16


@dataclass
class Batch:
    regions: Tensor  # (B, R, REGION_DIM); padded regions hold noise
    region_mask: Tensor  # (B, R) bool
    words: Tensor  # (B, W, WORD_DIM); padded words hold noise
    word_mask: Tensor  # (B, W) bool
    answers: Tensor  # (B,) the colour asked for
    target: Tensor  # (B,) the index of the region the question is about

    def __len__(self) -> int:
        return len(self.answers)

    def take(self, rows: Tensor) -> Batch:
        return Batch(*(field[rows] for field in (self.regions, self.region_mask, self.words, self.word_mask,
                                                 self.answers, self.target)))  # fmt: skip


def make_split(count: int, seed: int) -> Batch:
    """``count`` questions. The embeddings are the task's, the same for every split (seed 0); the rest
    (images, questions, noise) comes from ``seed``."""
    world = torch.Generator().manual_seed(0)
    colour_vectors = torch.randn(COLOURS, REGION_DIM, generator=world)
    shape_vectors = torch.randn(SHAPES, REGION_DIM, generator=world)
    word_vectors = torch.randn(FILLERS + SHAPES, WORD_DIM, generator=world)
    g = torch.Generator().manual_seed(seed)
    region_count = torch.randint(3, MAX_REGIONS + 1, (count,), generator=g)
    shapes = torch.argsort(torch.rand(count, MAX_REGIONS, generator=g), -1)  # distinct shapes per image
    colours = torch.randint(0, COLOURS, (count, MAX_REGIONS), generator=g)
    region_mask = torch.arange(MAX_REGIONS) < region_count[:, None]
    regions = (
        colour_vectors[colours]
        + shape_vectors[shapes]
        + 0.1 * torch.randn(count, MAX_REGIONS, REGION_DIM, generator=g)
    )
    regions = torch.where(region_mask[..., None], regions, 3 * torch.randn(regions.shape, generator=g))
    target = (torch.rand(count, generator=g) * region_count).long()  # one of the real regions
    rows = torch.arange(count)
    answers = colours[rows, target]
    word_count = torch.randint(3, MAX_WORDS + 1, (count,), generator=g)
    word_ids = torch.randint(0, FILLERS, (count, MAX_WORDS), generator=g)
    position = (torch.rand(count, generator=g) * word_count).long()
    word_ids[rows, position] = FILLERS + shapes[rows, target]  # the shape word, somewhere in the question
    word_mask = torch.arange(MAX_WORDS) < word_count[:, None]
    words = word_vectors[word_ids] + 0.05 * torch.randn(count, MAX_WORDS, WORD_DIM, generator=g)
    words = torch.where(word_mask[..., None], words, 3 * torch.randn(words.shape, generator=g))
    return Batch(regions, region_mask, words, word_mask, answers, target)
