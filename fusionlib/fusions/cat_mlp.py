r"""Cat+MLP: concatenate the inputs, then a multilayer perceptron.

Axis legend: ``*`` broadcast leading dims, ``h`` hidden features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import layers, options
from .._registry import register
from ..analytics import mlp_flops, mlp_parameters
from ..plain import apply_mlp, copy_linears
from ._hidden import _HiddenLayers

__all__ = ["ConcatMLP"]


@register("cat_mlp", aliases=("concat_mlp",))
class ConcatMLP(_HiddenLayers, free_form=True):
    r"""Cat+MLP fusion: $y = \mathrm{MLP}([x_1; \dots; x_n])$, the non-bilinear baseline.

    Layers ``sum(input_dims) -> dimensions[0] -> ... -> dimensions[-1] -> output_dim``, with the
    activation and dropout after every hidden layer. Inputs with different leading dims are not
    expanded to concatenate them: the first layer is applied to each input with its slice of the
    weight, and the results broadcast when summed.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        linears: the ``nn.Linear`` layers; ``linears[0]`` has ``sum(input_dims)`` input features.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.ConcatMLP((26, 256), 7, dimensions=(64,))
        >>> fusion(torch.randn(4, 5, 26), torch.randn(4, 1, 256)).shape
        torch.Size([4, 5, 7])
    """

    dimensions: tuple[int, ...] = options.sizes(
        default=(500, 500), doc="hidden widths; () for a single linear layer", examples=((), (12,), (12, 7))
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "dimensions": (12, 7), "dropout_hidden": 0.1}
    benchmark_settings = {"beef": {"dimensions": (256, 256)}, "vqa": {"dimensions": (500, 500)}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.build_layers(sum(self.input_dims), device=device, dtype=dtype)

    def _first_layer(self, first: nn.Linear, inputs: list[Tensor]) -> Tensor:
        if torch.compiler.is_compiling():
            shapes = [x.shape[:-1] for x in inputs]
            if any(shape != shapes[0] for shape in shapes[1:]):
                return self._sliced_first_layer(first, inputs)
            return layers.linear_call(first, torch.cat(inputs, -1))
        # Eager: concatenate, and slice the weight only where torch.cat refuses (leading dims that differ
        # and broadcast, which the input check accepted): comparing the shapes first cost 2 us a call.
        try:
            joined = torch.cat(inputs, -1)
        except RuntimeError:
            return self._sliced_first_layer(first, inputs)
        return layers.linear_call(first, joined)

    def _sliced_first_layer(self, first: nn.Linear, inputs: Sequence[Tensor]) -> Tensor:
        # Leading dims differ: W [x_1; x_2] = W_1 x_1 + W_2 x_2, which broadcasts without expanding.
        slices = torch.split(first.weight, list(self.input_dims), dim=-1)
        partial = [F.linear(x, w) for x, w in zip(inputs, slices)]
        return sum(partial[1:], partial[0]) + first.bias

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        # No projections and no output layer: the skeleton's stages would only hand the inputs through
        # (1.5 us of a 35 us call at BEEF's sizes, batch 1).
        return self.merge(list(inputs))

    def merge(self, projected: list[Tensor]) -> Tensor:
        # _modules, not attributes: nn.Module's attribute lookup costs as much as a small op at batch 1.
        modules: dict[str, Any] = self._modules
        first, *rest = modules["linears"]._modules.values()
        hidden = self._first_layer(first, projected)
        return layers.hidden_layers(
            hidden, rest, modules.get("hidden_activation"), modules.get("hidden_dropout")
        )

    def plain_formulation(self) -> nn.Module:
        return PlainConcatMLP(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        widths = (sum(dims), *hp["dimensions"], out)
        return mlp_parameters(widths)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        widths = (sum(dims), *hp["dimensions"], out)
        return mlp_flops(widths, batch)


class PlainConcatMLP(nn.Module):
    """``torch.cat`` and a stack of ``nn.Linear`` layers."""

    def __init__(self, fusion: ConcatMLP) -> None:
        super().__init__()
        self.linears = copy_linears(fusion.linears)
        self.activation = fusion.activ_hidden

    def forward(self, *inputs: Tensor) -> Tensor:
        z = torch.cat(inputs, 1)
        return apply_mlp(z, self.linears, self.activation)
