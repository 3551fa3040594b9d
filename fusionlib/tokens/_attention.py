r"""Multi-head attention with masks on both sides, shared by the attention-based token modules.

$$\mathrm{MHA}(Z, C) = [\,H_1; \dots; H_h\,] W_o + b_o,\qquad
H_k = \operatorname{softmax}_{j\ \mathrm{allowed}}\Big(\frac{Q_k K_k^\top}{\sqrt{d/h}}\Big) V_k$$

with $Q = Z W_q + b_q$, $K = C W_k + b_k$, $V = C W_v + b_v$ split into $h$ heads. A query may attend to
a key when the key is real (and, with a causal offset, when $j \le i + \text{offset}$). A query row with
no key it may attend gets exactly zero from the attention (output layer included), with finite
gradients: it runs a softmax over every key (finite), and the result is multiplied by 0. The attention runs through
``torch.nn.functional.scaled_dot_product_attention``, except where the maps are asked for and where the
keys are few and the problems many (`use_scores`): there torch's CPU kernel is slower than the scores
written out.

Axis legend: ``*`` leading dims, ``h`` heads, ``q``/``k`` query and key positions, ``e`` head width.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn

from .._validation import check_positive_int
from ._masks import masked_softmax

__all__ = ["MultiHeadAttention", "allowed_pairs", "attend", "use_scores"]

# Below these, torch 2.13's CPU ``scaled_dot_product_attention`` is slower than ``softmax(QKᵀ)V`` written
# out: at 14 keys (MCAN's words) with 64 or more (sample, head) pairs the written-out scores took 0.46-0.93x
# SDPA's time in 33 of 36 measurements (1 and 2 threads, forward and backward; the other three 1.08-1.20x);
# at 24-36 keys the sign changed between runs, and at batch 1 (8 pairs) SDPA is faster. ``python benchmarks/token_kernels.py --sweep --threads 1 2``.
SHORT_KEYS = 16
MANY_PROBLEMS = 64


def allowed_pairs(
    query_mask: Tensor | None, key_mask: Tensor | None, queries: int, keys: int, causal: bool = False
) -> Tensor | None:
    """``(*, 1, queries, keys)`` bool: True where a query may attend a key (``None``: everywhere).

    ``causal`` is MulT's cross-length mask: query ``i`` sees key ``j`` only when ``j <= i + |keys -
    queries|``, with ranks and counts taken over each row's real tokens. A padded query row keeps its keys (its output is zeroed afterwards), so that only keys
    decide what is attended.
    """
    allowed = None if key_mask is None else key_mask[..., None, None, :]
    if causal:
        # Counted over each row's real tokens, so that padding moves neither the ranks nor the offset.
        device = (
            key_mask.device if key_mask is not None else query_mask.device if query_mask is not None else None
        )
        q_rank = torch.arange(queries, device=device) if query_mask is None else query_mask.cumsum(-1) - 1
        k_rank = torch.arange(keys, device=device) if key_mask is None else key_mask.cumsum(-1) - 1
        q_count = torch.tensor(queries, device=device) if query_mask is None else query_mask.sum(-1)
        k_count = torch.tensor(keys, device=device) if key_mask is None else key_mask.sum(-1)
        offset = (k_count - q_count).abs()[..., None, None]
        future = (k_rank[..., None, :] <= q_rank[..., :, None] + offset).unsqueeze(-3)  # (*, 1, q, k)
        allowed = future if allowed is None else allowed & future
    return allowed


def use_scores(q: Tensor, k: Tensor) -> bool:
    """Whether `attend` writes the scores out rather than calling SDPA: at most `SHORT_KEYS` keys and at
    least `MANY_PROBLEMS` (sample, head) pairs, outside a compiled graph (which keeps one path for every
    batch size)."""
    return (
        not torch.compiler.is_compiling()
        and k.shape[-2] <= SHORT_KEYS
        and q.shape[:-2].numel() >= MANY_PROBLEMS
    )


def attend(q: Tensor, k: Tensor, v: Tensor, allowed: Tensor | None, has_key: Tensor | None, dropout: float,
           need_weights: bool) -> tuple[Tensor, Tensor | None]:  # fmt: skip
    """Scaled dot-product attention of ``q (*, h, q, e)`` over ``k``, ``v (*, h, k, e)``: the output
    ``(*, h, q, e)``, and the weights ``(*, h, q, k)`` where ``need_weights`` (``None`` otherwise).
    ``has_key`` is ``allowed.any(-1, keepdim=True)``, the queries that may attend a key (given with
    ``allowed``, which the caller also needs it for)."""
    if need_weights:
        scores = torch.matmul(q, k.transpose(-1, -2)) * q.shape[-1] ** -0.5
        weights = masked_softmax(scores, allowed, -1)
        dropped = F.dropout(weights, dropout) if dropout else weights
        return torch.matmul(dropped, v), weights
    if use_scores(q, k):
        return written_out(q, k, v, allowed, has_key, dropout), None
    if allowed is None or has_key is None:
        return F.scaled_dot_product_attention(q, k, v, dropout_p=dropout), None
    # SDPA gives NaN for a row that may attend nothing: such rows attend everything, then are zeroed.
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed | ~has_key, dropout_p=dropout)
    return out * has_key, None


def written_out(q: Tensor, k: Tensor, v: Tensor, allowed: Tensor | None, has_key: Tensor | None,
                dropout: float) -> Tensor:  # fmt: skip
    """SDPA's output as ``softmax(QKᵀ/√e) V``: a row that may attend nothing gets uniform weights over its
    fill (finite), then 0; in float16 and bfloat16 the softmax is taken in float32."""
    scores = torch.matmul(q, k.transpose(-1, -2)) * q.shape[-1] ** -0.5
    weights = masked_softmax(scores, allowed, -1, zero_empty=False)  # an empty row: zeroed below
    if dropout:
        weights = F.dropout(weights, dropout)
    out = torch.matmul(weights, v)
    return out if has_key is None else out * has_key


class MultiHeadAttention(nn.Module):
    """Multi-head attention of ``dim``-wide queries over ``context_dim``-wide keys and values.

    Attributes:
        query, key, value: ``nn.Linear`` to ``dim`` (from ``dim``, ``context_dim``, ``context_dim``).
        output: ``nn.Linear(dim, dim)``.
    """

    def __init__(
        self,
        dim: int,
        heads: int,
        *,
        context_dim: int | None = None,
        dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.heads = check_positive_int(owner, "heads", heads)
        if dim % heads:
            raise ValueError(f"{owner}: dim={dim} must be a multiple of heads={heads}")
        context_dim = dim if context_dim is None else context_dim
        self.dropout = dropout
        self.query = nn.Linear(dim, dim, device=device, dtype=dtype)
        self.key = nn.Linear(context_dim, dim, device=device, dtype=dtype)
        self.value = nn.Linear(context_dim, dim, device=device, dtype=dtype)
        self.output = nn.Linear(dim, dim, device=device, dtype=dtype)

    def forward(self, x: Tensor, context: Tensor, allowed: Tensor | None, need_weights: bool = False
                ) -> tuple[Tensor, Tensor | None]:  # fmt: skip
        """``x (*, q, dim)`` over ``context (*, k, context_dim)`` -> ``(*, q, dim)``, and the weights
        ``(*, heads, q, k)`` where ``need_weights``."""
        leading = torch.broadcast_shapes(x.shape[:-2], context.shape[:-2])
        x = x.expand(*leading, *x.shape[-2:])
        context = context.expand(*leading, *context.shape[-2:])
        if context.shape[-2] == 0:  # no key at all: exactly 0, as for a row whose keys are all padding
            out = x.new_zeros(*x.shape[:-1], self.output.out_features)
            weights = x.new_zeros(*leading, self.heads, x.shape[-2], 0) if need_weights else None
            return out, weights
        q, k, v = (
            rearrange(layer(source), "... t (h e) -> ... h t e", h=self.heads)
            for layer, source in ((self.query, x), (self.key, context), (self.value, context))
        )
        dropout = self.dropout if self.training else 0.0
        has_key = None if allowed is None else allowed.any(-1, keepdim=True)  # (*, 1, q, 1)
        heads, weights = attend(q, k, v, allowed, has_key, dropout, need_weights)
        out = self.output(rearrange(heads, "... h t e -> ... t (h e)"))
        if has_key is not None:  # a query with no key gets 0, not the output layer's bias
            out = out * has_key.squeeze(-3)
        return out, weights
