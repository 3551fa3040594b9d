"""The roles an option can play in a fusion: which skeleton slot it fills, under one name everywhere.

A fusion's option is read by the skeleton through its role, never through its name: a dropout declared
``role="output_dropout"`` is the dropout on the output, whatever else the class declares. Each role has
one option name across every fusion (``dropout_input`` is the input dropout of all of them), so one
configuration swaps fusions; `fusionlib.options_for` keeps the part of it that one fusion takes.

An option named like a slot (``dropout_*``, ``activ_*``, ``dropout``, ``activation``) must declare its
role: a misspelt ``dropout_ouput`` is refused when its class is created, not silently left unapplied.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["ROLES", "Role", "RoleName", "looks_like_a_slot"]

RoleName = Literal[
    "projection_width",
    "merged_width",
    "shared_projection",
    "projection_bias",
    "input_activation",
    "input_dropout",
    "normalization",
    "pre_output_dropout",
    "pre_pool_dropout",
    "output_activation",
    "output_dropout",
    "hidden_activation",
    "hidden_dropout",
]


@dataclass(frozen=True)
class Role:
    """What an option does in the skeleton.

    Attributes:
        name: the role, as ``Option.roles`` holds it.
        option: the one name an option of this role has, in every fusion.
        where: the stage it applies at, for the documentation.
        by_skeleton: ``True``: `fusionlib.Fusion`'s stages apply it; ``False``: the fusion's own code does
            (its merge or its forward), and the role only fixes the name and the meaning.
    """

    name: str
    option: str
    where: str
    by_skeleton: bool = True


ROLES: dict[str, Role] = {
    role.name: role
    for role in (
        Role("projection_width", "mm_dim", "the width of each input's projection ``W_i x_i + b_i``"),
        Role("merged_width", "mm_dim", "the width of the merge's output, the output layer's input"),
        Role("shared_projection", "shared", "one projection for every input (equal input_dims)"),
        Role("projection_bias", "bias", "the input projections' biases"),
        Role("input_activation", "activ_input", "after each input projection"),
        Role("input_dropout", "dropout_input", "after each input projection and its activation"),
        Role("normalization", "normalize", "signed square root then L2, between merge and output layer"),
        Role("pre_output_dropout", "dropout_pre_lin", "after the normalisation, before the output layer"),
        Role(
            "pre_pool_dropout",
            "dropout_pre_norm",
            "on the expanded product, before sum pooling (MFB, MFH)",
            by_skeleton=False,
        ),
        Role("output_activation", "activ_output", "after the output layer"),
        Role("output_dropout", "dropout_output", "on the output, last"),
        Role("hidden_activation", "activ_hidden", "after each hidden layer of an MLP", by_skeleton=False),
        Role("hidden_dropout", "dropout_hidden", "after each hidden activation of an MLP", by_skeleton=False),
    )
}

_SLOT_PREFIXES = ("dropout_", "activ_")
_SLOT_NAMES = ("dropout", "activation")


def looks_like_a_slot(name: str) -> bool:
    """Whether an option of this name reads as a dropout or activation slot (and so needs a role)."""
    return name.startswith(_SLOT_PREFIXES) or name in _SLOT_NAMES
