"""The BEEF model: a driver (R(2+1)D + GRU trajectory decoder) and an explanation module on top.

Axis legend: ``b`` batch, ``k`` trajectory point (13: 6 past, current, 6 future), ``c`` channels.

- Driver: the clip goes through the backbone; its last feature ``f_t`` (pooled ``layer4``) and the
  blinker embedding ``g_t`` are concatenated and repeated ``K = 13`` times as the input sequence of a GRU
  (hidden 256), whose every step goes through one linear head to an ``(x, y)`` point.
- Explainers, each mapping what the driver computed to 7 cause logits:
  ``beef`` fuses the flattened predicted trajectory ``m_t`` (26) with the pooled layer-L feature
  ``v_t^L`` through any fusionlib fusion (``pooling="attention"``: ``v_t^L`` pooled over the layer's
  positions with an attention the trajectory guides, rather than averaged); ``multihead`` is a linear head on ``f_t``; ``multihead_blinker``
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
from .backbone import LAYER_NAMES, BackboneSpec, R2Plus1D, pool_activations, spatial_maps

POINTS = 13
BLINKER_DIM = 32
GRU_HIDDEN = 256
BASELINES = ("driver", "multihead", "multihead_blinker", "layer")
METHODS = ("beef", *BASELINES)
POOLINGS = ("mean", "attention")
ATTENTION_SCORER: dict[str, Any] = {"fusion": "mlb", "mm_dim": 64}
"""How `SpatialAttention` scores a position against the trajectory: MLB (ReLU on both projections, no
output activation), which is BAN's bilinear attention (`fusionlib.BilinearAttention`) with the trajectory
as its single query token."""


def check_pooling(pooling: str) -> None:
    if pooling not in POOLINGS:
        raise ValueError(f"unknown pooling {pooling!r}; choose one of {list(POOLINGS)}")


@dataclass(frozen=True)
class ModelConfig:
    """Which explainer, on which layer, with which fusion and pooling of the layer (for ``beef``):
    ``pooling`` is ``mean`` (the paper's space-time average) or ``attention`` (`SpatialAttention`)."""

    method: str = "beef"
    fusion: str = "block"
    layer: str = "layer3"
    detach_trajectory: bool = False
    pooling: str = "mean"

    def __post_init__(self) -> None:
        check_choices("method", self.method, METHODS, self.layer, self.fusion)
        check_pooling(self.pooling)
        if self.pooling != "mean" and self.method != "beef":
            raise ValueError(
                f"pooling={self.pooling!r} is BEEF's option; method {self.method!r} pools by mean"
            )

    @property
    def label(self) -> str:
        """A short name for tables: the fusion (and an attention pooling) for BEEF, the baseline otherwise."""
        if self.method == "beef":
            return f"beef[{self.fusion}]" + ("" if self.pooling == "mean" else f"+{self.pooling}")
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
    """Backbone and trajectory decoder; returns the trajectory, the pooled activations and, for each
    layer in ``maps``, its map averaged over time, ``"{layer}_map" (b, c, h, w)`` (`spatial_maps`)."""

    def __init__(self, spec: BackboneSpec) -> None:
        super().__init__()
        self.backbone = R2Plus1D(spec)
        self.decoder = TrajectoryDecoder(spec.widths[-1])

    def forward(
        self, frames: torch.Tensor, blinker: torch.Tensor, maps: tuple[str, ...] = ()
    ) -> dict[str, torch.Tensor]:
        activations = self.backbone(frames)
        pooled = pool_activations(activations, LAYER_NAMES)
        embedding = self.decoder.blinker_embedding(blinker)
        trajectory = self.decoder(pooled["layer4"], embedding)
        return {"trajectory": trajectory, "blinker_embedding": embedding, **pooled,
                **spatial_maps(activations, maps)}  # fmt: skip


class Explainer(nn.Module):
    """Maps the driver's outputs (a dict as `Driver` returns) to cause logits ``(b, 7)``; ``maps`` names
    the layers whose spatial maps it reads (`Driver`'s ``maps``)."""

    maps: tuple[str, ...] = ()

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def attention_weights(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """Where the explainer looks, ``(b, h, w)`` over a layer's map; None for one that does not attend."""
        return None


class SpatialAttention(nn.Module):
    r"""``v_t^L`` as the positions of the layer's map weighted by an attention the trajectory guides:

    $$a = \mathrm{softmax}_{p}\, s(m_t, x_p),\qquad v_t^L = \sum_p a_p\, x_p$$

    over the ``h·w`` positions ``x_p`` of the map averaged over time, ``s`` scoring each against the
    flattened trajectory ``m_t`` (`ATTENTION_SCORER`, in `fusionlib.AttentionPool`).

    Shape: ``trajectory (b, 26)``, ``feature_map (b, c, h, w)`` -> ``(b, c)``; `weights` -> ``(b, h, w)``.
    """

    def __init__(self, layer_dim: int) -> None:
        super().__init__()
        self.pool = fl.AttentionPool(2 * POINTS, layer_dim, glimpses=1, **ATTENTION_SCORER)

    def forward(self, trajectory: torch.Tensor, feature_map: torch.Tensor) -> torch.Tensor:
        return self.pool(trajectory, rearrange(feature_map, "b c h w -> b (h w) c"))

    def weights(self, trajectory: torch.Tensor, feature_map: torch.Tensor) -> torch.Tensor:
        """The attention over the map's positions, ``(b, h, w)``, summing to 1 over each map."""
        weights = self.pool.attention(trajectory, rearrange(feature_map, "b c h w -> b (h w) c"))
        return rearrange(weights, "b 1 (h w) -> b h w", h=feature_map.shape[2])


class FusionExplainer(Explainer):
    """BEEF: ``fusion(m_t, v_t^L)`` with ``m_t`` the predicted trajectory flattened to 26 values, and
    ``v_t^L`` the layer's space-time average (``pooling="mean"``, the paper's) or its positions weighted
    by `SpatialAttention` (``pooling="attention"``).

    A fusion whose output size its inputs fix (FiLM's is its first input's) is followed by a linear
    layer to the 7 causes.
    """

    def __init__(
        self,
        fusion: str,
        layer: str,
        layer_dim: int,
        detach_trajectory: bool = False,
        pooling: str = "mean",
        **options: Any,
    ) -> None:
        super().__init__()
        check_pooling(pooling)
        self.layer, self.detach_trajectory = layer, detach_trajectory
        self.attention = SpatialAttention(layer_dim) if pooling == "attention" else None
        self.maps = (layer,) if self.attention is not None else ()
        # The inputs by name: the trajectory first (BEEF's m_t), then the layer it explains with.
        dims = {"trajectory": 2 * POINTS, layer: layer_dim}
        fixed = fl.get_fusion_class(fusion).required_output_dim(tuple(dims.values()))
        width = len(CAUSES) if fixed is None else fixed
        self.fusion = fl.create(fusion, dims, width, **{**settings_for(fusion), **options})
        self.head = None if width == len(CAUSES) else nn.Linear(width, len(CAUSES))

    def forward(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``outputs["present"]`` (``(b, 2)`` bool, a fusion built with ``missing_inputs=True``) marks the
        trajectory or the feature absent from a frame."""
        flat = self._trajectory(outputs)
        feature = outputs[self.layer]
        if self.attention is not None:
            feature = self.attention(flat, outputs[f"{self.layer}_map"])
        fused = self.fusion({"trajectory": flat, self.layer: feature}, present=outputs.get("present"))
        return fused if self.head is None else self.head(fused)

    def attention_weights(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """`SpatialAttention.weights` ``(b, h, w)``; None when it pools by mean."""
        if self.attention is None:
            return None
        return self.attention.weights(self._trajectory(outputs), outputs[f"{self.layer}_map"])

    def _trajectory(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        trajectory = outputs["trajectory"]
        if self.detach_trajectory:
            trajectory = trajectory.detach()
        return rearrange(trajectory, "b k xy -> b (k xy)")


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
        return FusionExplainer(
            config.fusion, config.layer, dims[config.layer], config.detach_trajectory, config.pooling
        )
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

    @property
    def maps(self) -> tuple[str, ...]:
        """The layers whose spatial maps the explainer reads."""
        return () if self.explainer is None else self.explainer.maps

    def forward(self, frames: torch.Tensor, blinker: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{"trajectory": (b, 13, 2), "logits": (b, 7) unless method is driver, pooled layers...}``, and
        the maps the explainer reads."""
        outputs = self.driver(frames, blinker, self.maps)
        if self.explainer is not None:
            outputs["logits"] = self.explainer(outputs)
        return outputs
