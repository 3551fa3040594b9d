r"""BLOCK and BlockTucker: bilinear fusions whose core is block-superdiagonal (Ben-Younes et al., 2019).

Axis legend: ``*`` broadcast leading dims, ``g`` chunks of one size, ``s`` chunk size, ``r`` rank.
The ``mm_dim`` projected features are split into ``chunks`` chunks (`fusionlib.functional.chunk_sizes`);
chunk ``c`` has its own core $\mathcal{D}_c$ and the cores sit on the diagonal of the full core.
All chunks of one size run in one batched contraction: there is no Python loop over chunks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn

from .. import functional as F
from .._layers import ChunkedBilinear, ChunkedLinear, apply_layer
from .._registry import register
from .._validation import check_choice, check_positive_int
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ._common import ProjectedFusion, check_projected_hyperparameters

__all__ = ["Block", "BlockTucker"]

POSITIONS = ("before_cat", "after_cat")


def check_chunks(owner: str, hp: dict[str, Any]) -> dict[str, Any]:
    hp["chunks"] = check_positive_int(owner, "chunks", hp["chunks"])
    if hp["chunks"] > hp["mm_dim"]:
        raise ValueError(
            f"{owner}: chunks must be at most mm_dim={hp['mm_dim']} (each chunk needs a feature), "
            f"got chunks={hp['chunks']}"
        )
    hp["pos_norm"] = check_choice(owner, "pos_norm", hp["pos_norm"], POSITIONS)
    return hp


class _ChunkedFusion(ProjectedFusion):
    """ProjectedFusion with the chunk split and per-chunk or after-concatenation normalisation."""

    chunks: int
    pos_norm: str

    @property
    def chunk_sizes(self) -> tuple[int, ...]:
        """The size of each chunk, in order."""
        return F.chunk_sizes(self.mm_dim, self.chunks)

    def _finish(self, groups: list[Tensor]) -> Tensor:  # type: ignore[override]
        """Normalise per chunk or after concatenation, then the output layer."""
        if self.normalize and self.pos_norm == "before_cat":
            groups = [F.power_normalize(group) for group in groups]
        fused = F.merge_last(groups)
        if self.normalize and self.pos_norm == "after_cat":
            fused = F.power_normalize(fused)
        return apply_layer(self.output_dropout, self.linear_out(apply_layer(self.pre_lin_dropout, fused)))


@register("block")
class Block(_ChunkedFusion):
    r"""BLOCK fusion: a bilinear map whose core is block-superdiagonal with rank-``R`` blocks.

    $$\tilde x_i = W_i x_i + b_i,\qquad
    z_c = \sum_{r=1}^{R} \prod_{i=1}^{n} \big(A^{(i)}_{c,r}\, \tilde x_{i,c} + a^{(i)}_{c,r}\big),\qquad
    y = W_o\,\mathrm{norm}([z_1; \dots; z_C]) + b_o$$

    Each chunk $c$ (of size $s_c$) is a block-term of multilinear rank $(s_c, s_c, s_c)$ whose core has
    CP rank ``R``: for two inputs the full core is $\mathcal{D} = \operatorname{diag}(\mathcal{D}_1,
    \dots, \mathcal{D}_C)$ and $y = \mathcal{T} \times_1 x_1 \times_2 x_2$ (Eq. 1 of BEEF). With more
    inputs every rank term is the product of ``n`` projections. From "BLOCK: Bilinear Superdiagonal
    Fusion for Visual Question Answering and Visual Relationship Detection" (AAAI 2019).

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 1600, as block.bootstrap.pytorch).
        chunks: number of diagonal blocks (default 20); ``ceil`` sizes, the last chunk smaller.
        rank: CP rank of each block (default 15).
        shared: one projection and one set of block factors for every input (equal input_dims).
        normalize: signed square root then L2 normalisation (default True, as the reference).
        pos_norm: ``"before_cat"`` normalises each chunk, ``"after_cat"`` their concatenation.
        dropout_input: dropout after the input projections.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        projections.linears: ``nn.Linear(input_dims[i], mm_dim)`` (one if shared).
        merges[i].weights[g]: ``(chunks of size s_g, s_g, rank * s_g)`` block factors (input-major),
            rank the slow index of the output.
        linear_out: ``nn.Linear(mm_dim, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.Block(input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
        >>> fusion(torch.randn(12, 26), torch.randn(12, 256)).shape
        torch.Size([12, 7])
        >>> fl.count_parameters(fusion)
        208263
    """

    rank: int

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1600,
        chunks: int = 20,
        rank: int = 15,
        shared: bool = False,
        normalize: bool = True,
        pos_norm: Literal["before_cat", "after_cat"] = "before_cat",
        dropout_input: float = 0.0,
        dropout_pre_lin: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, chunks=chunks, rank=rank, shared=shared,
            normalize=normalize, pos_norm=pos_norm, dropout_input=dropout_input,
            dropout_pre_lin=dropout_pre_lin, dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self._build_common(factory)
        merge_count = 1 if self.shared else len(self.input_dims)
        self.merges = nn.ModuleList(
            ChunkedLinear(self.chunk_sizes, self.rank, **factory) for _ in range(merge_count)
        )

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)
        hp["rank"] = check_positive_int(cls.__name__, "rank", hp["rank"])
        return check_chunks(cls.__name__, hp)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        projected = self._project(inputs)
        merges = [self.merges[0]] * len(inputs) if self.shared else list(self.merges)
        weights = [merge.weights for merge in merges]
        biases = [merge.biases for merge in merges]
        groups = F.block_terms(projected, weights, biases, merges[0].groups, self.rank)  # type: ignore[arg-type]
        return self._finish(groups)

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim, rank = hp["mm_dim"], hp["rank"]
        merge = sum(rank * s * s + rank * s for s in F.chunk_sizes(mm_dim, hp["chunks"]))
        merge_count = 1 if hp["shared"] else len(dims)
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"])
            + merge_count * merge
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim, rank = hp["mm_dim"], hp["rank"]
        merge = sum(linear_flops(s, rank * s, batch) for s in F.chunk_sizes(mm_dim, hp["chunks"]))
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + len(dims) * merge + linear_flops(mm_dim, out, batch)


@register("block_tucker")
class BlockTucker(_ChunkedFusion):
    r"""BlockTucker fusion: a block-superdiagonal core whose blocks are full Tucker cores.

    $$\tilde x = W_1 x + b_1,\quad \tilde y = W_2 y + b_2,\quad
    z_{c,j} = \tilde x_c^\top \mathcal{D}_{c,j}\, \tilde y_c + d_{c,j},\quad
    y = W_o\,\mathrm{norm}([z_1; \dots; z_C]) + b_o$$

    Each chunk of size $s_c$ has a full $s_c \times s_c \times s_c$ core, so the fusion is binary.
    From "BLOCK" (Ben-Younes et al., AAAI 2019).

    Args:
        input_dims: last dimension of the two inputs.
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 1600).
        chunks: number of diagonal blocks (default 20).
        shared: one projection for both inputs (equal input_dims).
        normalize: signed square root then L2 normalisation (default True, as the reference).
        pos_norm: ``"before_cat"`` (default) or ``"after_cat"``.
        dropout_input: dropout after the input projections.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        cores.weights[g]: ``(chunks of size s_g, s_g, s_g, s_g)`` (output, first, second input).

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.BlockTucker((26, 256), 7, mm_dim=64, chunks=4)
        >>> fusion(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    max_inputs = 2

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1600,
        chunks: int = 20,
        shared: bool = False,
        normalize: bool = True,
        pos_norm: Literal["before_cat", "after_cat"] = "before_cat",
        dropout_input: float = 0.0,
        dropout_pre_lin: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, chunks=chunks, shared=shared, normalize=normalize,
            pos_norm=pos_norm, dropout_input=dropout_input, dropout_pre_lin=dropout_pre_lin,
            dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self._build_common(factory)
        self.cores = ChunkedBilinear(self.chunk_sizes, **factory)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)
        return check_chunks(cls.__name__, hp)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        x, y = self._project(inputs)
        return self._finish(self.cores(x, y))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        cores = sum(s**3 + s for s in F.chunk_sizes(mm_dim, hp["chunks"]))
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"]) + cores + linear_parameters(mm_dim, out)
        )

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        # Per chunk: contract one input with the core (s -> s * s), then the other (s -> 1 per output).
        cores = sum(2 * batch * (s**3 + s**2) for s in F.chunk_sizes(mm_dim, hp["chunks"]))
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + cores + linear_flops(mm_dim, out, batch)
