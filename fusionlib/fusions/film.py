r"""FiLM: feature-wise linear modulation of the features by a context (Perez et al., 2018).

Axis legend: ``*`` broadcast leading dims, ``c`` features (or channels) modulated, ``k`` context features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._missing import column
from .._registry import register
from .._validation import as_int
from ..analytics import linear_flops, linear_parameters
from ..layers import linear_call
from ..plain import copy_linear

__all__ = ["FiLM", "feature_modulation"]


def feature_modulation(features: Tensor, scale_shift: Tensor, channel_dim: int) -> Tensor:
    r"""$y = (1 + \Delta\gamma) \odot x + \beta$, with $(\Delta\gamma, \beta)$ the two halves of ``scale_shift``.

    ``channel_dim=-1``: ``features (*, c)``, ``scale_shift (*, 2c)`` (broadcast). ``channel_dim=k >= 0``:
    ``features (*lead, c, *spatial)`` with ``k`` leading dims, ``scale_shift (*lead, 2c)``, the same scale
    and shift at every spatial position. Shape: the features'.
    """
    delta_gamma, beta = scale_shift.chunk(2, dim=-1)
    if channel_dim != -1:
        spatial = features.dim() - channel_dim - 1
        delta_gamma, beta = (t.reshape(*t.shape, *([1] * spatial)) for t in (delta_gamma, beta))
    # (1 + dgamma) made fresh, as the authors': a product with dgamma itself would keep the whole
    # scale_shift (of which it is a view) for backward, twice the memory.
    return torch.addcmul(beta, 1 + delta_gamma, features)


def _check_channel_dim(owner: str, name: str, value: Any) -> int:
    number = as_int(value)
    if number is None or number < -1:
        raise ValueError(f"{owner}: {name} must be -1 (the last dim) or a dim >= 0, got {value!r}")
    return number


@register("film")
class FiLM(Fusion, free_form=True):
    r"""FiLM fusion: the context predicts a scale and a shift of each feature (or channel) of the features.

    $$(\Delta\gamma, \beta) = W c + b,\qquad y = (1 + \Delta\gamma) \odot x + \beta$$

    Asymmetric: the first input is modulated (``output_dim == input_dims[0]``), the second is the
    context. The scale is predicted around 1, as in the authors' code, so a fresh FiLM is close to the
    identity on the features. ``channel_dim=1`` modulates the channels of ``(B, C, H, W, ...)`` maps
    with a ``(B, d_c)`` context, the same at every position; the default ``-1`` modulates the last
    dimension, and the leading dims broadcast as in every fusion. From "FiLM: Visual Reasoning with a
    General Conditioning Layer" (AAAI 2018).

    Shape:
        ``channel_dim=-1``: features ``(*, input_dims[0])``, context ``(*, input_dims[1])`` (broadcast),
        output ``(*, input_dims[0])``. ``channel_dim=k``: features ``(*lead, input_dims[0], *spatial)``
        with ``k`` leading dims, context ``(*lead, input_dims[1])``, output the features' shape.

    Attributes:
        modulation: ``nn.Linear(input_dims[1], 2 * input_dims[0])``, $\Delta\gamma$ then $\beta$.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.create("film", input_dims=(128, 4096), output_dim=128)
        >>> fl.count_parameters(fusion)
        1048832
        >>> maps = fl.FiLM((64, 300), 64, channel_dim=1)(torch.randn(2, 64, 7, 7), torch.randn(2, 300))
        >>> maps.shape
        torch.Size([2, 64, 7, 7])
    """

    channel_dim: int = options.value(default=-1, doc="the features' axis modulated: -1 the last, 1 the channels of (B, C, H, W) maps", check=_check_channel_dim, examples=(-1,))  # fmt: skip

    max_inputs = 2
    small_config = {"input_dims": (6, 9), "output_dim": 6}
    # At the presets' inputs, with the output its first input fixes (26 for beef, 2400 for vqa).
    benchmark_settings = {"beef": {}, "vqa": {}}

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        if output_dim != input_dims[0]:
            raise ValueError(
                f"FiLM: output_dim must equal input_dims[0]={input_dims[0]} (the modulated features keep "
                f"their size), got output_dim={output_dim}"
            )
        return hyperparameters

    @classmethod
    def required_output_dim(cls, input_dims: Sequence[int]) -> int:
        return int(input_dims[0])

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        features, context = self.input_dims
        self.modulation = nn.Linear(context, 2 * features, device=device, dtype=dtype)

    def check_inputs(self, inputs: Sequence[Any]) -> None:
        if self.channel_dim == -1:
            super().check_inputs(inputs)
            return
        if len(inputs) != 2:
            raise ValueError(f"FiLM: expected 2 inputs (features, context), got {len(inputs)}")
        features, context = inputs
        if not (isinstance(features, Tensor) and isinstance(context, Tensor)):
            raise TypeError("FiLM: the features and the context must be Tensors")
        k, (channels, width) = self.channel_dim, self.input_dims
        if features.dim() <= k or features.shape[k] != channels:
            raise ValueError(
                f"FiLM: input 0 (the features) must have {channels} channels at dim {k} (channel_dim), "
                f"got shape {tuple(features.shape)}"
            )
        if context.dim() == 0 or context.shape[-1] != width:
            raise ValueError(
                f"FiLM: input 1 (the context) must have last dimension {width} (input_dims[1]), "
                f"got shape {tuple(context.shape)}"
            )
        try:
            torch.broadcast_shapes(context.shape[:-1], features.shape[:k])
        except RuntimeError:
            raise ValueError(
                f"FiLM: the context's leading dims {tuple(context.shape[:-1])} must broadcast with the "
                f"features' {k} leading dims {tuple(features.shape[:k])} (channel_dim={k})"
            ) from None

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        features, context = inputs
        modulation = self._modules["modulation"]
        return feature_modulation(features, linear_call(modulation, context), self.channel_dim)  # type: ignore[arg-type]

    absent_inputs = (
        "the features: a learned placeholder; the context: excluded exactly (no modulation, the features "
        "pass unchanged)"
    )
    placeholder_inputs = (0,)

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        features, context = inputs
        placeholder = self.placeholders["0"]
        has_features, has_context = column(present, 0), column(present, 1)
        if self.channel_dim != -1:
            # present is (*lead, 2) for features (*lead, C, *spatial): each flag over a sample's whole map.
            spatial = features.dim() - self.channel_dim - 1
            has_features, has_context = (
                flag.unflatten(-1, (1,) * (1 + spatial)) for flag in (has_features, has_context)
            )
            placeholder = placeholder.view(-1, *(1,) * spatial)
        features = torch.where(has_features, features, placeholder)
        modulated = self.fusion_forward(features, torch.where(column(present, 1), context, 0))
        return torch.where(has_context, modulated, features)

    def batch_shape(self, inputs: Sequence[Tensor]) -> torch.Size:
        features, context = inputs
        lead = features.shape[:-1] if self.channel_dim == -1 else features.shape[: self.channel_dim]
        return torch.broadcast_shapes(lead, context.shape[:-1])

    def plain_formulation(self) -> nn.Module:
        return PlainFiLM(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        features, context = dims
        return linear_parameters(context, 2 * features)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        features, context = dims
        return linear_flops(context, 2 * features, batch)


class PlainFiLM(nn.Module):
    """The authors' FiLM layer: an ``nn.Linear`` on the context, split into scale and shift."""

    def __init__(self, fusion: FiLM) -> None:
        super().__init__()
        self.modulation = copy_linear(fusion.modulation.weight, fusion.modulation.bias)

    def forward(self, features: Tensor, context: Tensor) -> Tensor:
        gammas, betas = torch.split(self.modulation(context), features.shape[1], dim=1)
        return (1 + gammas) * features + betas
