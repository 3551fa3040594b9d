"""The BEEF model: a driver (R(2+1)D + GRU trajectory decoder) and an explanation module on top.

Axis legend: ``b`` batch, ``k`` trajectory point (13: 6 past, current, 6 future), ``c`` channels.

- Driver: the clip goes through the backbone; its last feature ``f_t`` (pooled ``layer4``) and the
  blinker embedding ``g_t`` are concatenated and repeated ``K = 13`` times as the input sequence of a GRU
  (hidden 256), whose every step goes through one linear head to an ``(x, y)`` point.
- Explainers, each mapping what the driver computed to 7 cause logits:
  ``beef`` fuses the flattened predicted trajectory ``m_t`` (26) with the pooled layer-L feature
  ``v_t^L`` through any fusionlib fusion; ``multihead`` is a linear head on ``f_t``; ``multihead_blinker``
  the same on ``[f_t; g_t]``; ``layer`` a 2-layer perceptron on ``v_t^L`` alone; ``driver`` has no
  explainer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from einops import rearrange, repeat
from torch import nn

import fusionlib as fl

from ...fusion_settings import settings_for
from ..world.labels import BLINKERS, CAUSES
from .backbone import LAYER_NAMES, BackboneSpec, R2Plus1D, pool_activations

POINTS = 13
BLINKER_DIM = 32
GRU_HIDDEN = 256
BASELINES = ("driver", "multihead", "multihead_blinker", "layer")
METHODS = ("beef", *BASELINES)


@dataclass(frozen=True)
class ModelConfig:
    """Which explainer, on which layer, with which fusion (for ``beef``)."""

    method: str = "beef"
    fusion: str = "block"
    layer: str = "layer3"
    detach_trajectory: bool = False

    def __post_init__(self) -> None:
        check_choices("method", self.method, METHODS, self.layer, self.fusion)

    @property
    def label(self) -> str:
        """A short name for tables: the fusion for BEEF, the baseline otherwise."""
        if self.method == "beef":
            return f"beef[{self.fusion}]"
        return f"layer[{self.layer}]" if self.method == "layer" else self.method


def check_choices(what: str, method: str, methods: tuple[str, ...], layer: str, fusion: str) -> None:
    """Raise naming the choices when ``method`` or ``layer`` is unknown, or BEEF's fusion is not registered."""
    if method not in methods:
        raise ValueError(f"unknown {what} {method!r}; choose one of {list(methods)}")
    if layer not in LAYER_NAMES:
        raise ValueError(f"unknown layer {layer!r}; choose one of {list(LAYER_NAMES)}")
    if method == "beef":
        fl.get_fusion_class(fusion)  # raises with the registered names listed


class TrajectoryDecoder(nn.Module):
    """``[f_t; g_t]`` repeated 13 times through a GRU, a linear head per step: ``(b, 13, 2)`` points."""

    def __init__(self, feature_dim: int) -> None:
        super().__init__()
        self.blinker_embedding = nn.Embedding(len(BLINKERS), BLINKER_DIM)
        self.gru = nn.GRU(feature_dim + BLINKER_DIM, GRU_HIDDEN, batch_first=True)
        self.head = nn.Linear(GRU_HIDDEN, 2)

    def forward(self, feature: torch.Tensor, blinker_embedding: torch.Tensor) -> torch.Tensor:
        sequence = repeat(torch.cat([feature, blinker_embedding], dim=-1), "b c -> b k c", k=POINTS)
        hidden, _ = self.gru(sequence)
        return self.head(hidden)


class Driver(nn.Module):
    """Backbone and trajectory decoder; returns the trajectory and the pooled activations."""

    def __init__(self, spec: BackboneSpec) -> None:
        super().__init__()
        self.backbone = R2Plus1D(spec)
        self.decoder = TrajectoryDecoder(spec.widths[-1])

    def forward(self, frames: torch.Tensor, blinker: torch.Tensor) -> dict[str, torch.Tensor]:
        pooled = pool_activations(self.backbone(frames), LAYER_NAMES)
        embedding = self.decoder.blinker_embedding(blinker)
        trajectory = self.decoder(pooled["layer4"], embedding)
        return {"trajectory": trajectory, "blinker_embedding": embedding, **pooled}


class Explainer(nn.Module):
    """Maps the driver's outputs (a dict as `Driver` returns) to cause logits ``(b, 7)``."""

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError


class FusionExplainer(Explainer):
    """BEEF: ``fusion(m_t, v_t^L)`` with ``m_t`` the predicted trajectory flattened to 26 values.

    A fusion whose output size its inputs fix (FiLM's is its first input's) is followed by a linear
    layer to the 7 causes.
    """

    def __init__(
        self, fusion: str, layer: str, layer_dim: int, detach_trajectory: bool = False, **options: Any
    ) -> None:
        super().__init__()
        self.layer, self.detach_trajectory = layer, detach_trajectory
        # The inputs by name: the trajectory first (BEEF's m_t), then the layer it explains with.
        dims = {"trajectory": 2 * POINTS, layer: layer_dim}
        fixed = fl.get_fusion_class(fusion).required_output_dim(tuple(dims.values()))
        width = len(CAUSES) if fixed is None else fixed
        self.fusion = fl.create(fusion, dims, width, **{**settings_for(fusion), **options})
        self.head = None if width == len(CAUSES) else nn.Linear(width, len(CAUSES))

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``outputs["present"]`` (``(b, 2)`` bool, a fusion built with ``missing_inputs=True``) marks the
        trajectory or the feature absent from a frame."""
        trajectory = outputs["trajectory"]
        if self.detach_trajectory:
            trajectory = trajectory.detach()
        flat = rearrange(trajectory, "b k xy -> b (k xy)")
        inputs = {"trajectory": flat, self.layer: outputs[self.layer]}
        fused = self.fusion(inputs, present=outputs.get("present"))
        return fused if self.head is None else self.head(fused)


class MultiHeadExplainer(Explainer):
    """A linear head on the last feature, optionally with the blinker embedding beside it."""

    def __init__(self, feature_dim: int, with_blinker: bool) -> None:
        super().__init__()
        self.with_blinker = with_blinker
        self.head = nn.Linear(feature_dim + (BLINKER_DIM if with_blinker else 0), len(CAUSES))

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        feature = outputs["layer4"]
        if self.with_blinker:
            feature = torch.cat([feature, outputs["blinker_embedding"]], dim=-1)
        return self.head(feature)


class LayerExplainer(Explainer):
    """A 2-layer perceptron on the pooled layer-L feature: no trajectory, no fusion."""

    def __init__(self, layer: str, layer_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.layer = layer
        self.mlp = nn.Sequential(nn.Linear(layer_dim, hidden), nn.ReLU(), nn.Linear(hidden, len(CAUSES)))

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.mlp(outputs[self.layer])


def build_explainer(config: ModelConfig, spec: BackboneSpec) -> Explainer | None:
    dims = spec.layer_dims()
    if config.method == "beef":
        return FusionExplainer(config.fusion, config.layer, dims[config.layer], config.detach_trajectory)
    if config.method in ("multihead", "multihead_blinker"):
        return MultiHeadExplainer(dims["layer4"], with_blinker=config.method == "multihead_blinker")
    if config.method == "layer":
        return LayerExplainer(config.layer, dims[config.layer])
    return None


class DrivingModel(nn.Module):
    """The driver and its explainer, trained jointly: the explanation loss reaches the driver."""

    def __init__(self, spec: BackboneSpec, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.driver = Driver(spec)
        self.explainer = build_explainer(config, spec)

    def forward(self, frames: torch.Tensor, blinker: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{"trajectory": (b, 13, 2), "logits": (b, 7) unless method is driver, pooled layers...}``."""
        outputs = self.driver(frames, blinker)
        if self.explainer is not None:
            outputs["logits"] = self.explainer(outputs)
        return outputs
