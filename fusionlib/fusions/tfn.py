r"""TFN: the Tensor Fusion Network's outer product of the inputs, each extended by a 1 (Zadeh et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``z`` the ``prod(d_i + 1)`` fused features (the first input's
index the slowest), ``h`` hidden features.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import layers, options
from .._registry import register
from ..analytics import mlp_flops, mlp_parameters
from ..plain import apply_mlp, copy_linears
from ._hidden import _HiddenLayers

__all__ = ["TFN", "tensor_fusion"]


def tensor_fusion(inputs: Sequence[Tensor]) -> Tensor:
    r"""$z = \mathrm{vec}([1; x_1] \otimes [1; x_2] \otimes \dots \otimes [1; x_n])$, broadcasting the
    leading dims; the 1 comes first and the first input's index is the slowest, as in the authors' code.

    It holds every input, every product of two, ..., and the product of all: each interaction once.

    Shape: ``inputs[i] (*_i, d_i)`` -> ``(*, prod(d_i + 1))``.
    """
    fused: Tensor | None = None
    for x in inputs:
        extended = torch.nn.functional.pad(x, (1, 0), value=1.0)  # (*_i, d_i + 1), the 1 first
        fused = extended if fused is None else _outer(fused, extended)
    if fused is None:
        raise ValueError("tensor_fusion: no inputs")
    return fused


def _outer(a: Tensor, b: Tensor) -> Tensor:
    """``"... a, ... b -> ... (a b)"``, the first index the slower. Both ways below give the same values
    (each entry is one product); a broadcast product is faster for a few rows, a batched matrix product
    (whose backward is two more, not a reduction over the expanded tensor) for many, and is the one
    compiled code takes, where the number of rows may be symbolic."""
    if not torch.compiler.is_compiling() and a.shape[:-1].numel() <= _FEW_ROWS:
        return (a.unsqueeze(-1) * b.unsqueeze(-2)).flatten(-2)
    return torch.matmul(a.unsqueeze(-1), b.unsqueeze(-2)).flatten(-2)


_FEW_ROWS = 32


@register("tfn")
class TFN(_HiddenLayers):
    r"""TFN fusion: an MLP on the outer product of the inputs, each extended by a constant 1.

    $$z = \mathrm{vec}\big([1; x_1] \otimes \dots \otimes [1; x_n]\big) \in \mathbb{R}^{\prod_i (d_i + 1)},
    \qquad y = \mathrm{MLP}(z)$$

    $z$ holds each input, every pairwise product and every higher-order one, so the MLP sees all the
    interactions; it has no parameters, but its size is the product of the inputs' (``(4, 16, 64)``
    gives 5,525 features), and so is the first layer's. A TFN that cannot fit in memory is refused at
    construction, with its size. From "Tensor Fusion Network for Multimodal Sentiment Analysis" (EMNLP
    2017). The layers and options are `ConcatMLP`'s: ``prod(d_i + 1) -> dimensions[0] -> ... ->
    output_dim``, the activation and dropout after every hidden layer.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        linears: the ``nn.Linear`` layers; ``linears[0]`` has ``prod(d_i + 1)`` input features, ordered as
            `tensor_fusion` orders $z$.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.create("tfn", input_dims=(4, 16, 64), output_dim=1, dimensions=[32, 32])
        >>> fl.count_parameters(fusion)
        177921
        >>> fusion(torch.randn(8, 4), torch.randn(8, 16), torch.randn(8, 64)).shape
        torch.Size([8, 1])
    """

    dimensions: tuple[int, ...] = options.sizes(
        default=(128, 128), doc="hidden widths after the outer product; () for a single linear layer"
    )

    small_config = {"input_dims": (3, 4), "output_dim": 5, "dimensions": (6,), "dropout_hidden": 0.1}
    benchmark_settings = {
        "beef": {"dimensions": (128, 128)},
        "vqa": "the outer product of 2401 x 2049 features makes a first layer of 630 million weights",
    }

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.build_layers(math.prod(d + 1 for d in self.input_dims), device=device, dtype=dtype)

    absent_inputs = "excluded exactly: an absent input is 0, so [1; x] keeps only the 1 and the outer product is the other inputs' own"
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        modules: dict[str, Any] = self._modules  # as ConcatMLP: no nn.Module attribute lookups per call
        first, *rest = modules["linears"]._modules.values()
        hidden = layers.linear_call(first, tensor_fusion(projected))
        return layers.hidden_layers(
            hidden, rest, modules.get("hidden_activation"), modules.get("hidden_dropout")
        )

    def plain_formulation(self) -> nn.Module:
        return PlainTFN(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        widths = (math.prod(d + 1 for d in dims), *hp["dimensions"], out)
        return mlp_parameters(widths)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        widths = (math.prod(d + 1 for d in dims), *hp["dimensions"], out)
        return mlp_flops(widths, batch)


class PlainTFN(nn.Module):
    """The authors' code: concatenate a column of ones, batched outer products (``bmm``), ``nn.Linear``."""

    def __init__(self, fusion: TFN) -> None:
        super().__init__()
        self.linears = copy_linears(fusion.linears)
        self.activation = fusion.activ_hidden

    def forward(self, *inputs: Tensor) -> Tensor:
        batch = inputs[0].shape[0]
        ones = torch.ones(batch, 1, dtype=inputs[0].dtype, device=inputs[0].device)
        z = torch.cat((ones, inputs[0]), dim=1)
        for x in inputs[1:]:
            extended = torch.cat((ones, x), dim=1)
            z = torch.bmm(z.unsqueeze(2), extended.unsqueeze(1)).view(batch, -1)
        return apply_mlp(z, self.linears, self.activation)
