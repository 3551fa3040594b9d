"""The caption model of BEEF's BDD-X setting and its two baselines.

Axis legend: ``b`` segments, ``s`` attended slots (20), ``f`` features per slot.

- ``beef``: per slot, a fusion (any registered one, default BLOCK with the BEEF settings) of the layer-2
  feature and the decision feature (the driver's last layer), masked, read by the attention decoder;
- ``layer2``: the layer-2 feature alone (the paper's "Layer 2" row);
- ``decision``: the decision feature alone (the paper's "Decision features" row).

The official code flattens the ``b·s`` rows for its fusion and reshapes back; fusionlib's fusions take
``(b, s, f)`` inputs as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

import fusionlib as fl

from ...fusion_settings import settings_for
from ..model.driving import check_choices
from .data import SLOTS, CaptionInputs
from .decoder import AttentionDecoder

__all__ = ["METHODS", "CaptionConfig", "CaptionNet", "caption_loss"]

METHODS = ("beef", "layer2", "decision")


@dataclass(frozen=True)
class CaptionConfig:
    """Which caption model: ``method``, the fusion and fused width (``beef``), the layer, the LSTM size."""

    method: str = "beef"
    fusion: str = "block"
    layer: str = "layer2"
    fused_dim: int = 128
    hidden: int = 64

    def __post_init__(self) -> None:
        check_choices("caption method", self.method, METHODS, self.layer, self.fusion)

    @property
    def label(self) -> str:
        if self.method == "beef":
            return f"beef[{self.fusion}]"
        return self.layer if self.method == "layer2" else "decision"


class CaptionNet(nn.Module):
    """Slot features, then the attention decoder. ``forward`` returns ``(b, T - 1, v)`` log-probabilities."""

    def __init__(
        self, config: CaptionConfig, layer_dim: int, decision_dim: int, vocabulary_size: int
    ) -> None:
        super().__init__()
        self.config = config
        self.fusion: nn.Module | None = None
        if config.method == "beef":
            self.fusion = fl.create(
                config.fusion, (layer_dim, decision_dim), config.fused_dim, **settings_for(config.fusion)
            )
            feature_dim = config.fused_dim
        else:
            feature_dim = layer_dim if config.method == "layer2" else decision_dim
        self.decoder = AttentionDecoder(vocabulary_size, feature_dim, slots=SLOTS, hidden=config.hidden)

    def encode(self, inputs: CaptionInputs) -> Tensor:
        """``(b, s, f)`` slot features, zero on the masked slots."""
        if self.fusion is not None:
            features = self.fusion(inputs.layer, inputs.decision)
        else:
            features = inputs.layer if self.config.method == "layer2" else inputs.decision
        return features * inputs.mask[..., None]

    def forward(self, inputs: CaptionInputs) -> Tensor:
        return self.decoder(self.encode(inputs), inputs.tokens)

    @torch.no_grad()
    def generate(
        self, inputs: CaptionInputs, temperature: float = 0.0, generator: torch.Generator | None = None
    ) -> Tensor:
        """Token ids ``(b, 30)``: greedy at temperature 0, sampled otherwise."""
        return self.decoder.generate(self.encode(inputs), temperature=temperature, generator=generator)[0]


def caption_loss(log_probabilities: Tensor, tokens: Tensor) -> Tensor:
    """NLL of tokens ``1…T-1`` over every position, ``<NULL>`` padding included (as the official loss)."""
    return nn.functional.nll_loss(log_probabilities.flatten(0, 1), tokens[:, 1:].flatten())
