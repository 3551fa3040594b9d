r"""Cat+MLP: concatenate the inputs, then a multilayer perceptron.

Axis legend: ``*`` broadcast leading dims, ``h`` hidden features.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any, cast

import torch
from torch import Tensor, nn
from torch.nn import functional as torch_F

from .. import _layers as layers
from .._base import Fusion
from .._layers import ACTIVATIONS
from .._registry import register
from .._validation import check_activation, check_dims, check_probability
from ..analytics import linear_flops, linear_parameters

__all__ = ["ConcatMLP"]


@register("cat_mlp", aliases=("concat_mlp",))
class ConcatMLP(Fusion):
    r"""Cat+MLP fusion: $y = \mathrm{MLP}([x_1; \dots; x_n])$, the non-bilinear baseline.

    Layers ``sum(input_dims) -> dimensions[0] -> ... -> dimensions[-1] -> output_dim``, with the
    activation and dropout after every hidden layer. Inputs with different leading dims are not
    expanded to concatenate them: the first layer is applied to each input with its slice of the
    weight, and the results broadcast when summed.

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        dimensions: hidden widths (default ``(500, 500)``, as block.bootstrap.pytorch: three linear
            layers); ``()`` gives a single linear layer.
        activation: activation after each hidden layer (default ``"relu"``; ``None`` for none).
        dropout: dropout after each hidden activation.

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

    dimensions: tuple[int, ...]
    activation: str | None
    dropout: float

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        dimensions: Sequence[int] = (500, 500),
        activation: str | None = "relu",
        dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims,
            output_dim,
            device=device,
            dtype=dtype,
            dimensions=dimensions,
            activation=activation,
            dropout=dropout,
        )
        widths = (sum(self.input_dims), *self.dimensions, self.output_dim)
        self.linears = nn.ModuleList(
            nn.Linear(i, o, device=device, dtype=dtype) for i, o in itertools.pairwise(widths)
        )
        self.hidden_activation = layers.activation(self.activation)
        self.hidden_dropout = layers.dropout(self.dropout)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = hyperparameters
        hp["dimensions"] = check_dims(cls.__name__, "dimensions", hp["dimensions"])
        hp["activation"] = check_activation(cls.__name__, "activation", hp["activation"], tuple(ACTIVATIONS))
        hp["dropout"] = check_probability(cls.__name__, "dropout", hp["dropout"])
        return hp

    def _first_layer(self, inputs: Sequence[Tensor]) -> Tensor:
        first = cast(nn.Linear, self.linears[0])
        if all(x.shape[:-1] == inputs[0].shape[:-1] for x in inputs[1:]):
            return first(torch.cat(list(inputs), dim=-1))
        # Leading dims differ: W [x_1; x_2] = W_1 x_1 + W_2 x_2, which broadcasts without expanding.
        slices = torch.split(first.weight, list(self.input_dims), dim=-1)
        partial = [torch_F.linear(x, w) for x, w in zip(inputs, slices)]
        return sum(partial[1:], partial[0]) + first.bias

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        hidden = self._first_layer(inputs)
        for layer in itertools.islice(self.linears, 1, None):
            hidden = layer(
                layers.apply_layer(self.hidden_dropout, layers.apply_layer(self.hidden_activation, hidden))
            )
        return hidden

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        widths = (sum(dims), *hp["dimensions"], out)
        return sum(linear_parameters(i, o) for i, o in itertools.pairwise(widths))

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        widths = (sum(dims), *hp["dimensions"], out)
        return sum(linear_flops(i, o, batch) for i, o in itertools.pairwise(widths))
