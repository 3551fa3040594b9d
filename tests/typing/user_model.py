"""A user's model, typed: what ``mypy --strict`` must accept (tests/test_typing.py also checks that it
rejects this file with a misspelt class, a misspelt option, or an option of the wrong type)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

import fusionlib as fl


class VQAHead(nn.Module):
    """Question and image features fused, then answer logits."""

    fusion: fl.MLB

    def __init__(self, question_dim: int, image_dim: int, answers: int) -> None:
        super().__init__()
        self.fusion = fl.MLB((question_dim, image_dim), answers, mm_dim=64, activ_input="tanh")
        self.block = fl.BLOCK(
            [question_dim, image_dim], answers, mm_dim=32, chunks=4, rank=3, dropout_input=0.1
        )
        self.former = fl.Block((question_dim, image_dim), answers, chunks=2, mm_dim=16)

    def forward(self, question: Tensor, image: Tensor) -> Tensor:
        width: int = self.fusion.mm_dim
        assert width == 64
        fused: Tensor = (
            self.fusion(question, image) + self.block(question, image) + self.former(question, image)
        )
        return fused


def build(name: str) -> fl.Fusion:
    return fl.create(name, (12, 20), 5, **fl.options_for(name, {"mm_dim": 16, "dropout_input": 0.1}))


head = VQAHead(12, 20, 5)
logits = head(torch.randn(2, 12), torch.randn(2, 20))
mixer: fl.Fusion = fl.ConcatMLP((12, 20), 5, dimensions=(8,), activ_hidden="relu")
named = fl.AttentionSum({"video": 12, "trajectory": 20}, 5)
by_name: Tensor = named(video=torch.randn(2, 12), trajectory=torch.randn(2, 20))
first_width: int = named.input_dims[0]
names: tuple[str, ...] | None = named.input_names
