r"""MulT: every modality attends over every other, then over itself (Tsai et al., "Multimodal Transformer
for Unaligned Multimodal Language Sequences", ACL 2019).

For $n$ streams $X_1, \dots, X_n$ of their own lengths, each projected to $d$ (bias-free):

$$H_t = \big[\mathrm{CM}_{s \to t}(X_t, X_s)\big]_{s \ne t} \in \mathbb{R}^{T_t \times (n-1)d},\qquad
h_t = \mathrm{read}\big(\mathrm{SA}_t(H_t)\big),\qquad
y = W_o\big(h + W_2\,\mathrm{Drop}(\mathrm{ReLU}(W_1 h + b_1)) + b_2\big) + b_o$$

with $\mathrm{CM}_{s \to t}$ a `CrossAttention` of stream $t$ over stream $s$, $\mathrm{SA}_t$ a
self-attention encoder of width $(n-1)d$, $h = [h_1; \dots; h_n]$, and $\mathrm{read}$ the last *real*
step (or the masked mean). MulT reads the last step, which is padding when sequences are right-padded.

Axis legend: ``*`` leading dims, ``T_i`` the length of stream ``i``, ``d`` = ``dim``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .._validation import (
    check_bool,
    check_choice,
    check_dims,
    check_mask_broadcasts,
    check_positive_int,
    check_probability,
)
from ._checks import check_tokens
from ._masks import token_mask, zero_padding
from ._module import TokenModule
from .cross_attention import CrossAttention

__all__ = ["MulT", "read_out"]

READOUTS = ("last", "mean")


def read_out(tokens: Tensor, mask: Tensor | None, how: str) -> Tensor:
    """``(*, T, D) -> (*, D)``: the last real token, or the mean of the real tokens; zeros where a row has
    none."""
    if tokens.shape[-2] == 0:  # no token at all: nothing is real
        return tokens.new_zeros(*tokens.shape[:-2], tokens.shape[-1])
    if mask is None:
        return tokens[..., -1, :] if how == "last" else tokens.mean(-2)
    mask = mask.expand(tokens.shape[:-1])  # a mask may have fewer leading dims than the tokens
    weights = mask.to(tokens.dtype)
    if how == "mean":
        return (tokens * weights.unsqueeze(-1)).sum(-2) / weights.sum(-1, keepdim=True).clamp_min(1)
    # The last real position: the largest index whose mask is True (0 when none, then zeroed).
    positions = torch.arange(mask.shape[-1], device=mask.device)
    last = torch.where(mask, positions, -1).amax(-1)
    picked = torch.take_along_dim(tokens, last.clamp_min(0)[..., None, None], -2).squeeze(-2)
    return picked * (last >= 0).unsqueeze(-1).to(tokens.dtype)


class MulT(TokenModule):
    r"""MulT: crossmodal attention for every ordered pair of streams, a self-attention encoder per target
    stream, a masked readout and a residual output block.

    Streams may have different lengths and their own masks. The defaults are MulT's architecture (width
    30, 5 heads, 5 layers, memory encoders of ``max(layers, 3)`` layers, one LayerNorm shared by query and
    context, $\sqrt{d}$ scaling, sinusoidal positions) and its MOSEI dropouts, except for two of its
    defects: MulT's cross-length causal mask is off (``causal=True`` restores it), and the readout takes
    the last *real* step (``readout="mean"``: the masked mean). With every stream unpadded, ``causal=True``
    and MulT's weights, the outputs are MulT's (its key and value copies drop out independently in
    training; here they share one dropout mask).

    Args:
        input_dims: the width of each stream (MOSEI: text 300, audio 74, vision 35).
        output_dim: width of the output.
        dim: width ``d`` of every crossmodal encoder.
        heads: attention heads.
        layers: layers of each crossmodal encoder.
        memory_layers: layers of each self-attention encoder (default ``max(layers, 3)``, as MulT).
        readout: ``"last"`` real step or masked ``"mean"``.
        attention_dropout: on the crossmodal attention weights; one value, or one per stream (applied
            where that stream is the context, as MulT's ``attn_dropout``, ``_a``, ``_v``: 0.1, 0, 0).
        memory_attention_dropout: on the self-attention encoders' weights (MulT: its ``attn_dropout``).
        dropout: residual and feed-forward dropout of every encoder (MulT's ``res_dropout``,
            ``relu_dropout``).
        embed_dropout: each encoder's embedding dropout.
        input_dropout: on each raw stream, one value or one per stream (MulT: ``embed_dropout`` on the
            text only).
        output_dropout: inside the residual output block.
        causal: MulT's cross-length mask in every encoder.
        token_dropout: in training, each real step of a stream is hidden, with this probability, from
            every attention that reads the stream (one draw per stream and sample, shared by its
            encoders; a row keeps at least one step); every step's own output is still computed.

    Shape:
        ``inputs[i] (*, T_i, input_dims[i])`` with broadcastable leading dims; ``masks[i] (*, T_i)`` or
        ``lengths[i] (*,)`` (``None`` entries for unpadded streams) -> ``(*, output_dim)``.

    Attributes:
        projections[i]: ``nn.Linear(input_dims[i], dim, bias=False)``, or ``None`` where already ``dim``.
        crossmodal[t][j]: the `CrossAttention` of stream ``t`` over the ``j``-th other stream.
        memories[t]: the self-attention `CrossAttention` of width ``(n - 1) · dim``.
        hidden_in, hidden_out, output: the residual block's layers and the output layer.

    Examples:
        >>> import torch, fusionlib as fl
        >>> mult = fl.MulT((300, 74, 35), output_dim=1)
        >>> fl.count_parameters(mult)
        1073731
        >>> text, audio, video = torch.randn(2, 50, 300), torch.randn(2, 375, 74), torch.randn(2, 500, 35)
        >>> mult(text, audio, video, lengths=[torch.tensor([50, 20]), None, None]).shape
        torch.Size([2, 1])
    """

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int = 1,
        dim: int = 30,
        heads: int = 5,
        layers: int = 5,
        *,
        memory_layers: int | None = None,
        readout: Literal["last", "mean"] = "last",
        attention_dropout: float | Sequence[float] = 0.1,
        memory_attention_dropout: float = 0.1,
        dropout: float = 0.1,
        embed_dropout: float = 0.25,
        input_dropout: float | Sequence[float] = 0.0,
        output_dropout: float = 0.0,
        causal: bool = False,
        token_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.input_dims = check_dims(owner, "input_dims", input_dims, min_length=2)
        count = len(self.input_dims)
        self.output_dim = check_positive_int(owner, "output_dim", output_dim)
        self.dim = check_positive_int(owner, "dim", dim)
        heads = check_positive_int(owner, "heads", heads)
        layers = check_positive_int(owner, "layers", layers, minimum=0)
        memory_layers = max(layers, 3) if memory_layers is None else memory_layers
        memory_layers = check_positive_int(owner, "memory_layers", memory_layers, minimum=0)
        self.readout = check_choice(owner, "readout", readout, READOUTS)
        context_dropouts = _per_stream(owner, "attention_dropout", attention_dropout, count)
        self.input_dropouts = _per_stream(owner, "input_dropout", input_dropout, count)
        memory_attention_dropout = check_probability(
            owner, "memory_attention_dropout", memory_attention_dropout
        )
        dropout = check_probability(owner, "dropout", dropout)
        embed_dropout = check_probability(owner, "embed_dropout", embed_dropout)
        self.output_dropout = check_probability(owner, "output_dropout", output_dropout)
        causal = check_bool(owner, "causal", causal)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)

        def encoder(width: int, depth: int, attention: float) -> CrossAttention:
            """One of MulT's encoders: shared norm, sqrt(d) scaling, positions, as its TransformerEncoder."""
            return CrossAttention(
                width, width, width, heads, depth, 4, dropout, attention_dropout=attention,
                embed_dropout=embed_dropout, shared_norm=True, scale_embeddings=True, positions=True,
                causal=causal, device=device, dtype=dtype,
            )  # fmt: skip

        self.projections = nn.ModuleList(
            nn.Identity()
            if width == self.dim
            else nn.Linear(width, self.dim, bias=False, device=device, dtype=dtype)
            for width in self.input_dims
        )
        self.crossmodal = nn.ModuleList(
            nn.ModuleList(
                encoder(self.dim, layers, context_dropouts[source])
                for source in range(count)
                if source != target
            )
            for target in range(count)
        )
        width = (count - 1) * self.dim
        self.memories = nn.ModuleList(
            encoder(width, memory_layers, memory_attention_dropout) for _ in range(count)
        )
        combined = count * width
        self.hidden_in = nn.Linear(combined, combined, device=device, dtype=dtype)
        self.hidden_out = nn.Linear(combined, combined, device=device, dtype=dtype)
        self.output = nn.Linear(combined, self.output_dim, device=device, dtype=dtype)
        self._record(input_dims=self.input_dims, output_dim=self.output_dim, dim=self.dim, heads=heads, layers=layers,
                     memory_layers=memory_layers, readout=self.readout, attention_dropout=context_dropouts,
                     memory_attention_dropout=memory_attention_dropout, dropout=dropout,
                     embed_dropout=embed_dropout, input_dropout=self.input_dropouts,
                     output_dropout=self.output_dropout, causal=causal, token_dropout=self.token_dropout)  # fmt: skip

    def forward(
        self,
        *inputs: Tensor,
        masks: Sequence[Tensor | None] | None = None,
        lengths: Sequence[Tensor | None] | None = None,
        return_attention: bool = False,
    ) -> Tensor | tuple[Tensor, dict[str, list[Tensor]]]:
        """``(*, output_dim)``; with ``return_attention`` also the weights of every encoder, by name
        (``"2<-0"``: stream 2 over stream 0; ``"2"``: stream 2's self-attention), one entry per layer."""
        streams, stream_masks, leading = self._checked(inputs, masks, lengths)
        keys = [
            self.kept_tokens(mask, leading, stream.shape[-2], stream.device)
            for stream, mask in zip(streams, stream_masks)
        ]
        projected = []
        for stream, mask, projection, rate in zip(
            streams, stream_masks, self.projections, self.input_dropouts
        ):
            # Zeroed before the projection: padding (NaN included) must not reach the weights' gradients.
            stream = zero_padding(stream, mask)
            stream = F.dropout(stream, rate, self.training) if rate else stream
            projected.append(projection(stream))
        readouts: list[Tensor] = []
        maps: dict[str, list[Tensor]] = {}

        def encode(encoder: nn.Module, name: str, *args: Tensor | None, keys: Tensor | None) -> Tensor:
            """One encoder's output; its maps kept under ``name`` where they are asked for."""
            out = cast(CrossAttention, encoder).encode(*args, keys=keys, return_attention=return_attention)  # type: ignore[arg-type]
            if isinstance(out, tuple):
                out, maps[name] = out
            return out

        for target, (encoders, memory) in enumerate(zip(self.crossmodal, self.memories)):
            sources = [source for source in range(len(streams)) if source != target]
            attended = [
                encode(encoder, f"{target}<-{source}", projected[target], projected[source], stream_masks[target],
                       stream_masks[source], keys=keys[source])
                for source, encoder in zip(sources, encoders)  # type: ignore[call-overload]
            ]  # fmt: skip
            joined = torch.cat([a.expand(*leading, *a.shape[-2:]) for a in attended], -1)
            encoded = encode(memory, f"{target}", joined, None, stream_masks[target], stream_masks[target],
                             keys=keys[target])  # fmt: skip
            readouts.append(read_out(encoded, stream_masks[target], self.readout))
        h = torch.cat(readouts, -1)  # each (*leading, (n - 1) · dim)
        hidden = F.relu(self.hidden_in(h))
        hidden = F.dropout(hidden, self.output_dropout, self.training) if self.output_dropout else hidden
        out = self.output(self.hidden_out(hidden) + h)
        return (out, maps) if return_attention else out

    def _checked(self, inputs: Sequence[Tensor], masks: Sequence[Tensor | None] | None,
                 lengths: Sequence[Tensor | None] | None
                 ) -> tuple[list[Tensor], list[Tensor | None], torch.Size]:  # fmt: skip
        owner = type(self).__name__
        count = len(self.input_dims)
        if len(inputs) != count:
            raise ValueError(
                f"{owner}: expected {count} streams (input_dims={list(self.input_dims)}), got {len(inputs)}"
            )
        masks = [None] * count if masks is None else list(masks)
        lengths = [None] * count if lengths is None else list(lengths)
        for name, values in (("masks", masks), ("lengths", lengths)):
            if len(values) != count:
                raise ValueError(
                    f"{owner}: {name} must have one entry (or None) per stream, {count}, got {len(values)}"
                )
        streams = [
            check_tokens(owner, f"inputs[{i}]", x, width)
            for i, (x, width) in enumerate(zip(inputs, self.input_dims))
        ]
        stream_masks = [
            token_mask(owner, f"masks[{i}]", mask, length, x.shape[-2], f"lengths[{i}]")
            for i, (x, mask, length) in enumerate(zip(streams, masks, lengths))
        ]
        try:
            leading = torch.broadcast_shapes(*(x.shape[:-2] for x in streams))
        except RuntimeError:
            shapes = ", ".join(str(tuple(x.shape[:-2])) for x in streams)
            raise ValueError(f"{owner}: the streams' leading dims do not broadcast: {shapes}") from None
        for i, mask in enumerate(stream_masks):
            if mask is not None:
                check_mask_broadcasts(owner, f"masks[{i}]", mask, leading, "the streams")
        masked = (mask.shape[:-1] for mask in stream_masks if mask is not None)
        return streams, stream_masks, torch.broadcast_shapes(leading, *masked)


def _per_stream(owner: str, name: str, value: float | Sequence[float], count: int) -> list[float]:
    """One probability, or one per stream, as a list of ``count``."""
    if isinstance(value, Sequence) and not isinstance(value, str):
        if len(value) != count:
            raise ValueError(
                f"{owner}: {name} must be one float or one per stream ({count}), got {list(value)}"
            )
        return [check_probability(owner, f"{name}[{i}]", v) for i, v in enumerate(value)]
    return [check_probability(owner, name, value)] * count
