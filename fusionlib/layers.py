"""Building blocks of the fusions: input projections, chunked merges, dropouts and activations.

Public: a fusion of your own may build on them, and `fusionlib.interop` reads `ACTIVATIONS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .functional import grouped_bilinear, grouped_linear, size_groups, split_last

try:  # the global hooks nn.Module's call runs (private to torch: without them, no fast path)
    from torch.nn.modules.module import (
        _global_backward_hooks,
        _global_backward_pre_hooks,
        _global_forward_hooks,
        _global_forward_pre_hooks,
    )

    _GLOBAL_HOOKS: tuple[dict[Any, Any], ...] | None = (
        _global_backward_hooks,
        _global_backward_pre_hooks,
        _global_forward_hooks,
        _global_forward_pre_hooks,
    )
except ImportError:  # pragma: no cover - a torch that moved them
    _GLOBAL_HOOKS = None

__all__ = [
    "ACTIVATIONS",
    "Activation",
    "ChunkedBilinear",
    "ChunkedLinear",
    "InputProjections",
    "activation",
    "dropout",
    "hidden_layers",
    "linear_call",
]

# Every elementwise activation of torch.nn.functional, by its name there: block.bootstrap.pytorch, MMF and
# ConfigILM call ``getattr(F, name)(x)``, so a checkpoint names one of these and runs it with its defaults
# (``rrelu`` included: the functional form is deterministic). An explicit table, not a getattr.
ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "celu": F.celu,
    "elu": F.elu,
    "gelu": F.gelu,
    "hardshrink": F.hardshrink,
    "hardsigmoid": F.hardsigmoid,
    "hardswish": F.hardswish,
    "hardtanh": F.hardtanh,
    "leaky_relu": F.leaky_relu,
    "logsigmoid": F.logsigmoid,
    "mish": F.mish,
    "relu": F.relu,
    "relu6": F.relu6,
    "rrelu": F.rrelu,
    "selu": F.selu,
    "sigmoid": torch.sigmoid,
    "silu": F.silu,
    "softplus": F.softplus,
    "softshrink": F.softshrink,
    "softsign": F.softsign,
    "tanh": torch.tanh,
    "tanhshrink": F.tanhshrink,
}


class Activation(nn.Module):
    """The activation ``torch.nn.functional.<name>`` with its defaults, as a module."""

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name = name

    @property
    def function(self) -> Callable[[Tensor], Tensor]:
        """The torch function itself (the fusions' hot path calls it without the module call)."""
        return ACTIVATIONS[self.name]

    def forward(self, x: Tensor) -> Tensor:
        # Looked up by name, not stored: the module then pickles as its name, whatever the function is.
        return ACTIVATIONS[self.name](x)

    def extra_repr(self) -> str:
        return self.name


def activation(name: str | None) -> Activation | None:
    """The activation module for a validated name; ``None`` (no module, nothing runs) for ``None``."""
    return None if name is None else Activation(name)


def dropout(p: float) -> nn.Dropout | None:
    """``nn.Dropout(p)``; ``None`` when ``p == 0``, so that no module call and no kernel run."""
    return nn.Dropout(p) if p > 0 else None


def linear_call(linear: nn.Module, x: Tensor) -> Tensor:
    """``linear(x)``, as ``F.linear`` on its parameters where the module call would do nothing more.

    At batch 1 ``nn.Module.__call__`` and the two attribute reads of ``nn.Linear.forward`` cost about
    5 us a layer here, as much as the product. The shortcut is taken only for an exact ``nn.Linear``
    with no hook of its own and no global one; anything else (a quantised, pruned, parametrised,
    hooked or subclassed layer) is called as a module, so it runs as it would anywhere.
    """
    if (
        type(linear) is nn.Linear
        and _GLOBAL_HOOKS is not None
        and not (
            linear._forward_hooks
            or linear._forward_pre_hooks
            or linear._backward_hooks
            or linear._backward_pre_hooks
            or any(_GLOBAL_HOOKS)
        )
    ):
        parameters = linear._parameters
        return F.linear(x, parameters["weight"], parameters["bias"])  # type: ignore[arg-type]
    return linear(x)


def hidden_layers(
    hidden: Tensor, linears: Sequence[nn.Module], activation: Activation | None, dropout: nn.Module | None
) -> Tensor:
    """The rest of an MLP after its first layer: ``activation -> dropout -> linear`` for each of
    ``linears`` (an absent activation or dropout is skipped; the activation runs as its function, a
    module call being as costly as the op at small batch)."""
    function = None if activation is None else activation.function
    for linear in linears:
        if function is not None:
            hidden = function(hidden)
        if dropout is not None:
            hidden = dropout(hidden)
        hidden = linear_call(linear, hidden)
    return hidden


def _uniform_(tensor: Tensor, fan_in: int) -> None:
    # The init of nn.Linear and nn.Bilinear: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases.
    bound = 1.0 / math.sqrt(fan_in)
    nn.init.uniform_(tensor, -bound, bound)


class InputProjections(nn.Module):
    """One ``nn.Linear`` per input to a common width, or a single one applied to every input."""

    def __init__(
        self, input_dims: Sequence[int], out_features: int, *, shared: bool, bias: bool = True, **factory: Any
    ) -> None:
        super().__init__()
        dims = input_dims[:1] if shared else input_dims
        self.linears = nn.ModuleList(nn.Linear(dim, out_features, bias=bias, **factory) for dim in dims)
        self.shared = shared

    def forward(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        if self.shared:
            return [linear_call(self.linears[0], x) for x in inputs]
        return [linear_call(linear, x) for linear, x in zip(self.linears, inputs)]


class _Chunked(nn.Module):
    """What the chunked layers share: a repr that says what the chunks are, not the parameter lists'
    ``Parameter containing: [...]`` (which it would print for each group)."""

    groups: tuple[tuple[int, int], ...]
    weights: nn.ParameterList

    def __repr__(self) -> str:
        return f"{self._get_name()}({self.extra_repr()})"

    def extra_repr(self) -> str:
        chunks = ", ".join(f"{count} of size {size}" for count, size in self.groups)
        weights = ", ".join("x".join(map(str, weight.shape)) for weight in self.weights)
        return f"chunks=[{chunks}], weights=[{weights}]"


class ChunkedLinear(_Chunked):
    r"""Per-chunk affine maps $s_c \to \text{expansion}\cdot s_c$, one batched contraction per chunk size.

    Attributes:
        weights[g]: ``(count_g, size_g, expansion * size_g)`` for each group of equal-size chunks, stored
            input-major (the transpose of ``nn.Linear``'s layout) so the batched multiply reads it as it is.
        biases[g]: ``(count_g, expansion * size_g)``. Both initialised like ``nn.Linear``.
    """

    def __init__(self, sizes: Sequence[int], expansion: int, **factory: Any) -> None:
        super().__init__()
        self.groups = size_groups(sizes)
        self.expansion = expansion
        self.weights = nn.ParameterList(
            torch.empty(count, size, expansion * size, **factory) for count, size in self.groups
        )
        self.biases = nn.ParameterList(
            torch.empty(count, expansion * size, **factory) for count, size in self.groups
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for (_, size), weight, bias in zip(self.groups, self.weights, self.biases):
            _uniform_(weight, size)
            _uniform_(bias, size)

    def forward(self, x: Tensor) -> list[Tensor]:
        """``(*, sum of sizes) -> [(*, count_g, expansion * size_g) per group]``."""
        parts = split_last(x, self.groups)
        return [grouped_linear(p, w, b) for p, w, b in zip(parts, self.weights, self.biases)]


class ChunkedBilinear(_Chunked):
    r"""Per-chunk full bilinear cores $z_{c,j} = x_c^\top W_{c,j} y_c + b_{c,j}$, batched per chunk size.

    Attributes:
        weights[g]: ``(count_g, size_g, size_g, size_g)`` (output, first input, second input).
        biases[g]: ``(count_g, size_g)``. Both initialised like ``nn.Bilinear``.
    """

    def __init__(self, sizes: Sequence[int], **factory: Any) -> None:
        super().__init__()
        self.groups = size_groups(sizes)
        self.weights = nn.ParameterList(
            torch.empty(count, size, size, size, **factory) for count, size in self.groups
        )
        self.biases = nn.ParameterList(torch.empty(count, size, **factory) for count, size in self.groups)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for (_, size), weight, bias in zip(self.groups, self.weights, self.biases):
            _uniform_(weight, size)
            _uniform_(bias, size)

    def forward(self, x: Tensor, y: Tensor) -> list[Tensor]:
        """``(*, sum of sizes)`` twice -> ``[(*, count_g, size_g) per group]``."""
        pairs = zip(split_last(x, self.groups), split_last(y, self.groups))
        return [grouped_bilinear(xg, yg, w, b) for (xg, yg), w, b in zip(pairs, self.weights, self.biases)]
