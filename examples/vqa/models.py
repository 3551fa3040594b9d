"""The four models compared: pooled features, query attention, bilinear attention, co-attention.

Each maps a `Batch`'s regions and words (with their masks) to colour logits, and says where it looked
(``where``: ``(B, R)`` weights over the regions, or ``None`` for the pooled model).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

import fusionlib as fl

from .data import COLOURS, REGION_DIM, WORD_DIM


class VQAModel(nn.Module):
    """What the example trains: colour logits from regions and words, and where it looked."""

    def forward(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor:
        raise NotImplementedError

    def where(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor | None:
        """``(B, R)`` weights over the regions, or ``None`` for a model that does not attend."""
        raise NotImplementedError


def masked_mean(tokens: Tensor, mask: Tensor) -> Tensor:
    weights = mask.to(tokens.dtype).unsqueeze(-1)
    return (torch.where(mask[..., None], tokens, 0) * weights).sum(-2) / weights.sum(-2).clamp_min(1)


class MeanBlock(VQAModel):
    """The masked means of the regions and of the words, fused by BLOCK."""

    def __init__(self) -> None:
        super().__init__()
        self.fusion = fl.BLOCK((WORD_DIM, REGION_DIM), COLOURS, mm_dim=64, chunks=4, rank=4)

    def forward(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor:
        return self.fusion(masked_mean(words, word_mask), masked_mean(regions, region_mask))

    def where(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor | None:
        return None


class AttentionBlock(VQAModel):
    """The question (its words' mean) attends over the regions (`fl.AttentionPool`, a BLOCK scorer); the
    attended region and the question are fused by BLOCK."""

    def __init__(self) -> None:
        super().__init__()
        self.pool = fl.AttentionPool(
            WORD_DIM, REGION_DIM, glimpses=1, fusion="block", mm_dim=32, chunks=4, rank=2
        )
        self.fusion = fl.BLOCK((WORD_DIM, REGION_DIM), COLOURS, mm_dim=64, chunks=4, rank=4)

    def forward(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor:
        question = masked_mean(words, word_mask)
        return self.fusion(question, self.pool(question, regions, region_mask))

    def where(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor | None:
        return self.pool.attention(masked_mean(words, word_mask), regions, region_mask)[:, 0]


class BANModel(VQAModel):
    """`fl.BAN` over regions and words, the masked sum of the words read out, then a linear classifier."""

    def __init__(self) -> None:
        super().__init__()
        self.ban = fl.BAN(REGION_DIM, WORD_DIM, glimpses=2, hidden=32, k=2, k_pool=1, readout="sum")
        self.classifier = nn.Linear(WORD_DIM, COLOURS)

    def forward(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor:
        return self.classifier(self.ban(regions, words, region_mask, word_mask))

    def where(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor | None:
        maps = self.ban.attention(regions, words, region_mask, word_mask)  # (B, G, R, W)
        return maps.sum((1, 3)) / maps.shape[1]


class CoAttentionModel(VQAModel):
    """MCAN: `fl.CoAttention` (words guide regions), each side pooled by `fl.SelfAttentionPool`, summed."""

    def __init__(self) -> None:
        super().__init__()
        self.layers = fl.CoAttention(WORD_DIM, REGION_DIM, dim=32, heads=4, layers=2, dropout=0.0)
        self.pool_words = fl.SelfAttentionPool(32, hidden=32, output_dim=32, dropout=0.0)
        self.pool_regions = fl.SelfAttentionPool(32, hidden=32, output_dim=32, dropout=0.0)
        self.norm = nn.LayerNorm(32)
        self.classifier = nn.Linear(32, COLOURS)

    def forward(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor:
        w, r = self.layers(words, regions, word_mask, region_mask)
        return self.classifier(self.norm(self.pool_words(w, word_mask) + self.pool_regions(r, region_mask)))

    def where(self, regions: Tensor, region_mask: Tensor, words: Tensor, word_mask: Tensor) -> Tensor | None:
        _, r = self.layers(words, regions, word_mask, region_mask)
        return self.pool_regions.attention(r, region_mask)[:, 0]


MODELS: dict[str, type[VQAModel]] = {
    "mean pooling + BLOCK": MeanBlock,
    "AttentionPool + BLOCK": AttentionBlock,
    "BAN": BANModel,
    "CoAttention + SelfAttentionPool": CoAttentionModel,
}
