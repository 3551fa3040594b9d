r"""BLOCK and BlockTucker: bilinear fusions whose core is block-superdiagonal (Ben-Younes et al., 2019).

Axis legend: ``*`` broadcast leading dims, ``g`` chunks of one size, ``s`` chunk size, ``r`` rank.
The ``mm_dim`` projected features are split into ``chunks`` chunks (`fusionlib.functional.chunk_sizes`);
chunk ``c`` has its own core $\mathcal{D}_c$ and the cores sit on the diagonal of the full core.
All chunks of one size run in one batched contraction: there is no Python loop over chunks.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ..functional import block_terms, chunk_sizes, merge_last, power_normalize
from ..layers import ChunkedBilinear, ChunkedLinear, InputProjections
from ..plain import chunk_parameters, copy_bilinear, copy_linear, copy_linears, reference_power_normalize

__all__ = ["BLOCK", "Block", "BlockTucker"]


class _ChunkedFusion(Fusion):
    """What Block and BlockTucker share: options, the chunk split, and where the normalisation runs."""

    mm_dim: int = options.size(
        default=1600,
        doc="width of the projected space",
        role=("projection_width", "merged_width"),
        examples=range(1, 25),
    )
    chunks: int = options.size(default=20, doc="number of diagonal blocks", examples=range(1, 7))
    shared: bool = options.flag(
        default=False,
        doc="one projection (and merge) for every input; equal input_dims",
        role="shared_projection",
    )
    normalize: bool = options.flag(
        default=True,
        doc="signed square root, then L2 normalisation (on by default, as in the reference)",
        role="normalization",
    )
    pos_norm: str = options.choice(
        default="before_cat",
        choices=("before_cat", "after_cat"),
        doc="normalise each chunk, or their concatenation",
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout after the input projections", role="input_dropout"
    )
    dropout_pre_lin: float = options.probability(
        default=0.0, doc="dropout before the output layer", role="pre_output_dropout"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    projections: InputProjections = options.built()
    linear_out: nn.Linear = options.built()

    @property
    def chunk_sizes(self) -> tuple[int, ...]:
        """The size of each chunk, in order."""
        return chunk_sizes(self.mm_dim, self.chunks)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = hyperparameters
        if hp["chunks"] > hp["mm_dim"]:
            raise ValueError(
                f"{cls.__name__}: chunks must be at most mm_dim={hp['mm_dim']} (each chunk needs a "
                f"feature), got chunks={hp['chunks']}"
            )
        return hp

    def _concatenate(self, groups: list[Tensor]) -> Tensor:
        """The chunks' results, each normalised first where ``pos_norm="before_cat"``."""
        if self.normalize and self.pos_norm == "before_cat":
            groups = [power_normalize(group) for group in groups]
        return merge_last(groups)

    def normalization(self, fused: Tensor) -> Tensor:
        return power_normalize(fused) if self.normalize and self.pos_norm == "after_cat" else fused

    def plain_formulation(self) -> nn.Module:
        return PlainChunked(self)


@register("block")
class BLOCK(_ChunkedFusion):
    r"""BLOCK fusion: a bilinear map whose core is block-superdiagonal with rank-``R`` blocks.

    $$\tilde x_i = W_i x_i + b_i,\qquad
    z_c = \sum_{r=1}^{R} \prod_{i=1}^{n} \big(A^{(i)}_{c,r}\, \tilde x_{i,c} + a^{(i)}_{c,r}\big),\qquad
    y = W_o\,\mathrm{norm}([z_1; \dots; z_C]) + b_o$$

    Each chunk $c$ (of size $s_c$) is a block-term of multilinear rank $(s_c, s_c, s_c)$ whose core has
    CP rank ``R``: for two inputs the full core is $\mathcal{D} = \operatorname{diag}(\mathcal{D}_1,
    \dots, \mathcal{D}_C)$ and $y = \mathcal{T} \times_1 x_1 \times_2 x_2$ (Eq. 1 of BEEF). With more
    inputs every rank term is the product of ``n`` projections. From "BLOCK: Bilinear Superdiagonal
    Fusion for Visual Question Answering and Visual Relationship Detection" (AAAI 2019).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        projections.linears: ``nn.Linear(input_dims[i], mm_dim)`` (one if shared).
        merges[i].weights[g]: ``(chunks of size s_g, s_g, rank * s_g)`` block factors (input-major),
            rank the slow index of the output.
        linear_out: ``nn.Linear(mm_dim, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.BLOCK(input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
        >>> fusion(torch.randn(12, 26), torch.randn(12, 256)).shape
        torch.Size([12, 7])
        >>> fl.count_parameters(fusion)
        208263
    """

    rank: int = options.size(default=15, doc="CP rank of each block", examples=range(1, 5))

    small_config = {
        "input_dims": (6, 9),
        "output_dim": 5,
        "mm_dim": 22,
        "chunks": 4,
        "rank": 3,
        "dropout_pre_lin": 0.1,
    }
    benchmark_settings = {
        "beef": {"mm_dim": 256, "chunks": 5, "rank": 5, "pos_norm": "after_cat"},
        "vqa": {"mm_dim": 1600, "chunks": 18, "rank": 15},
    }

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        merge_count = 1 if self.shared else len(self.input_dims)
        self.merges = nn.ModuleList(
            ChunkedLinear(self.chunk_sizes, self.rank, device=device, dtype=dtype) for _ in range(merge_count)
        )

    def merge(self, projected: list[Tensor]) -> Tensor:
        merges: list[Any] = [self.merges[0]] * len(projected) if self.shared else list(self.merges)
        weights = [merge.weights for merge in merges]
        biases = [merge.biases for merge in merges]
        return self._concatenate(block_terms(projected, weights, biases, merges[0].groups, self.rank))

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim, rank = hp["mm_dim"], hp["rank"]
        merge = sum(rank * s * s + rank * s for s in chunk_sizes(mm_dim, hp["chunks"]))
        merge_count = 1 if hp["shared"] else len(dims)
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"])
            + merge_count * merge
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        mm_dim, rank = hp["mm_dim"], hp["rank"]
        merge = sum(linear_flops(s, rank * s, batch) for s in chunk_sizes(mm_dim, hp["chunks"]))
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + len(dims) * merge + linear_flops(mm_dim, out, batch)


Block = BLOCK
"""The former name of `BLOCK` (as block.bootstrap.pytorch names it), kept as an alias."""


@register("block_tucker")
class BlockTucker(_ChunkedFusion):
    r"""BlockTucker fusion: a block-superdiagonal core whose blocks are full Tucker cores.

    $$\tilde x = W_1 x + b_1,\quad \tilde y = W_2 y + b_2,\quad
    z_{c,j} = \tilde x_c^\top \mathcal{D}_{c,j}\, \tilde y_c + d_{c,j},\quad
    y = W_o\,\mathrm{norm}([z_1; \dots; z_C]) + b_o$$

    Each chunk of size $s_c$ has a full $s_c \times s_c \times s_c$ core, so the fusion is binary.
    From "BLOCK" (Ben-Younes et al., AAAI 2019).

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
    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 14, "chunks": 3, "pos_norm": "after_cat"}
    benchmark_settings = {"beef": {"mm_dim": 256, "chunks": 5}, "vqa": {"mm_dim": 1600, "chunks": 20}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.cores = ChunkedBilinear(self.chunk_sizes, device=device, dtype=dtype)

    def merge(self, projected: list[Tensor]) -> Tensor:
        x, y = projected
        return self._concatenate(self.cores(x, y))

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim = hp["mm_dim"]
        cores = sum(s**3 + s for s in chunk_sizes(mm_dim, hp["chunks"]))
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"]) + cores + linear_parameters(mm_dim, out)
        )

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        mm_dim = hp["mm_dim"]
        # Per chunk: contract one input with the core (s -> s * s), then the other (s -> 1 per output).
        cores = sum(2 * batch * (s**3 + s**2) for s in chunk_sizes(mm_dim, hp["chunks"]))
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + cores + linear_flops(mm_dim, out, batch)


class PlainChunked(nn.Module):
    """Block and BlockTucker as the reference computes them: one Python iteration per chunk, an
    ``nn.Linear`` per chunk and input (Block) or an ``nn.Bilinear`` per chunk (BlockTucker)."""

    def __init__(self, fusion: _ChunkedFusion) -> None:
        super().__init__()
        self.sizes = list(fusion.chunk_sizes)
        self.normalize, self.pos_norm, self.shared = fusion.normalize, fusion.pos_norm, fusion.shared
        self.projections = copy_linears(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        if isinstance(fusion, BLOCK):
            self.rank = fusion.rank
            merges: list[Any] = list(fusion.merges)
            self.merges: Any = nn.ModuleList(
                nn.ModuleList(copy_linear(w.T, b) for w, b in chunk_parameters(merge.weights, merge.biases))
                for merge in merges
            )
        else:
            self.rank = 0
            core: Any = fusion.cores
            cores = chunk_parameters(core.weights, core.biases)
            self.cores = nn.ModuleList(copy_bilinear(w, b) for w, b in cores)

    def forward(self, *inputs: Tensor) -> Tensor:
        projections = [self.projections[0]] * len(inputs) if self.shared else list(self.projections)
        projected = [projection(x) for projection, x in zip(projections, inputs)]
        batch = projected[0].shape[0]
        chunked = [torch.split(x, self.sizes, dim=1) for x in projected]
        zs = []
        for index in range(len(self.sizes)):
            if self.rank:
                merges = [self.merges[0]] * len(inputs) if self.shared else list(self.merges)
                m = merges[0][index](chunked[0][index])
                for merge, chunks in zip(merges[1:], chunked[1:]):
                    m = m * merge[index](chunks[index])
                z = torch.sum(m.view(batch, self.rank, -1), 1)
            else:
                z = self.cores[index](chunked[0][index], chunked[1][index])
            if self.normalize and self.pos_norm == "before_cat":
                z = reference_power_normalize(z)
            zs.append(z)
        z = torch.cat(zs, 1)
        if self.normalize and self.pos_norm == "after_cat":
            z = reference_power_normalize(z)
        return self.linear_out(z)
