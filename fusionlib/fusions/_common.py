"""Hyperparameter checks shared by several fusion families."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import Tensor, nn

from .. import functional as F
from .._base import Fusion
from .._layers import ACTIVATIONS, InputProjections, apply_layer, dropout
from .._validation import check_activation, check_bool, check_positive_int, check_probability

__all__ = [
    "ProjectedFusion",
    "check_activations",
    "check_dropouts",
    "check_projected_hyperparameters",
]


def check_dropouts(owner: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Every ``dropout_*`` hyperparameter must be a probability in [0, 1)."""
    for name in [n for n in hp if n.startswith("dropout")]:
        hp[name] = check_probability(owner, name, hp[name])
    return hp


def check_activations(owner: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Every ``activ_*`` hyperparameter must be ``None`` or a name of ``fusionlib._layers.ACTIVATIONS``."""
    for name in [n for n in hp if n.startswith("activ")]:
        hp[name] = check_activation(owner, name, hp[name], tuple(ACTIVATIONS))
    return hp


def check_projected_hyperparameters(
    owner: str, input_dims: tuple[int, ...], hp: dict[str, Any]
) -> dict[str, Any]:
    """Checks for the fusions that project every input to ``mm_dim``: sizes, flags, dropouts."""
    hp["mm_dim"] = check_positive_int(owner, "mm_dim", hp["mm_dim"])
    if "shared" in hp:
        hp["shared"] = check_bool(owner, "shared", hp["shared"])
        if hp["shared"] and len(set(input_dims)) != 1:
            raise ValueError(
                f"{owner}: shared=True applies one projection to every input, so input_dims must be "
                f"equal, got {list(input_dims)}"
            )
    if "normalize" in hp:
        hp["normalize"] = check_bool(owner, "normalize", hp["normalize"])
    return check_activations(owner, check_dropouts(owner, hp))


class ProjectedFusion(Fusion):
    """Projections to ``mm_dim``, optional power normalisation, output layer and the three dropouts."""

    mm_dim: int
    shared: bool
    normalize: bool
    dropout_input: float
    dropout_pre_lin: float
    dropout_output: float

    def _build_common(self, factory: dict[str, Any]) -> None:
        self.projections = InputProjections(self.input_dims, self.mm_dim, shared=self.shared, **factory)
        self.linear_out = nn.Linear(self.mm_dim, self.output_dim, **factory)
        self.input_dropout = dropout(self.dropout_input)
        self.pre_lin_dropout = dropout(self.dropout_pre_lin)
        self.output_dropout = dropout(self.dropout_output)

    def _project(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        # .forward: the container itself has no hooks worth a module call per forward.
        return [apply_layer(self.input_dropout, p) for p in self.projections.forward(inputs)]

    def _finish(self, fused: Tensor) -> Tensor:
        if self.normalize:
            fused = F.power_normalize(fused)
        return apply_layer(self.output_dropout, self.linear_out(apply_layer(self.pre_lin_dropout, fused)))
