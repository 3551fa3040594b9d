"""What ConcatMLP and TFN share: the options and modules of the MLP after their first features."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

from .. import layers, options
from .._base import Fusion


class _HiddenLayers(Fusion):
    """An MLP's options (each fusion declares its own ``dimensions``) and its layers, built by
    `build_layers` from the first width the fusion computes."""

    dimensions: tuple[int, ...] = options.sizes(default=(), doc="hidden widths; () for a single linear layer")
    activ_hidden: str | None = options.activation(
        default="relu",
        doc="activation after each hidden layer",
        role="hidden_activation",
        renamed_from=("activation",),
    )
    dropout_hidden: float = options.probability(
        default=0.0,
        doc="dropout after each hidden activation",
        role="hidden_dropout",
        renamed_from=("dropout",),
    )

    def build_layers(
        self, first: int, *, device: torch.device | str | None, dtype: torch.dtype | None
    ) -> None:
        """``linears`` from ``first`` through ``dimensions`` to ``output_dim``, and the hidden activation
        and dropout between them."""
        widths: Sequence[int] = (first, *self.dimensions, self.output_dim)
        self.linears = nn.ModuleList(
            nn.Linear(i, o, device=device, dtype=dtype) for i, o in itertools.pairwise(widths)
        )
        self.hidden_activation = layers.activation(self.activ_hidden)
        self.hidden_dropout = layers.dropout(self.dropout_hidden)
