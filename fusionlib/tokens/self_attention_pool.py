r"""Attention pooling without a query: each token scores itself (MCAN's ``AttFlat``).

$$s_t = W_2\,\mathrm{Drop}(\mathrm{ReLU}(W_1 x_t + b_1)) + b_2 \in \mathbb{R}^G,\qquad
\alpha_{g,\cdot} = \operatorname{softmax}_{t\ \mathrm{real}}(s_{\cdot,g}),\qquad
y = W_o\,[\alpha_1^\top X; \dots; \alpha_G^\top X] + b_o$$

Axis legend: ``*`` leading dims, ``T`` tokens, ``D`` token width, ``G`` glimpses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .._validation import check_mask_broadcasts, check_positive_int, check_probability
from ..layers import linear_call
from ._checks import check_tokens
from ._masks import masked_softmax, token_mask, zero_padding
from ._module import TokenModule

__all__ = ["SelfAttentionPool"]


class SelfAttentionPool(TokenModule):
    r"""Pool a token set into one vector with ``glimpses`` attention maps scored by an MLP of each token.

    Padded tokens get weight exactly 0 and their values change nothing; a row with no real token pools
    to zeros, so its output is the output layer's bias, never NaN or the padding's average (MCAN's
    ``masked_fill(-1e9)`` averages the padding there, and overflows float16).

    Args:
        token_dim: width ``D`` of the tokens.
        glimpses: number of attention maps ``G``.
        hidden: width of the scoring MLP.
        output_dim: width of the output.
        dropout: inside the scoring MLP.
        token_dropout: in training, each real token is left out of the pooling with this probability
            (a row keeps at least one of its real tokens).

    Shape:
        ``tokens (*, T, token_dim)``, ``mask (*, T)`` (or ``lengths (*,)``) -> ``(*, output_dim)``;
        `attention` -> ``(*, glimpses, T)``.

    Attributes:
        score_hidden: ``nn.Linear(token_dim, hidden)``; score_out: ``nn.Linear(hidden, glimpses)``;
        output: ``nn.Linear(glimpses * token_dim, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> pool = fl.SelfAttentionPool(512, glimpses=1, hidden=512, output_dim=1024)
        >>> fl.count_parameters(pool)
        788481
        >>> pool(torch.randn(2, 14, 512), lengths=torch.tensor([14, 5])).shape
        torch.Size([2, 1024])
    """

    def __init__(
        self,
        token_dim: int,
        glimpses: int = 1,
        hidden: int = 512,
        output_dim: int = 1024,
        dropout: float = 0.1,
        *,
        token_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.token_dim = check_positive_int(owner, "token_dim", token_dim)
        self.glimpses = check_positive_int(owner, "glimpses", glimpses)
        hidden = check_positive_int(owner, "hidden", hidden)
        self.output_dim = check_positive_int(owner, "output_dim", output_dim)
        self.dropout = check_probability(owner, "dropout", dropout)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        self.score_hidden = nn.Linear(self.token_dim, hidden, device=device, dtype=dtype)
        self.score_out = nn.Linear(hidden, self.glimpses, device=device, dtype=dtype)
        self.output = nn.Linear(self.glimpses * self.token_dim, self.output_dim, device=device, dtype=dtype)
        self._record(token_dim=self.token_dim, glimpses=self.glimpses, hidden=hidden, output_dim=self.output_dim,
                     dropout=self.dropout, token_dropout=self.token_dropout)  # fmt: skip

    def forward(self, tokens: Tensor, mask: Tensor | None = None, *, lengths: Tensor | None = None) -> Tensor:
        """``(*, T, token_dim)`` -> ``(*, output_dim)``."""
        weights, tokens = self._weights(tokens, mask, lengths, maps=False)
        pooled = torch.matmul(weights, tokens)  # (*, G, T) @ (*, T, D) -> (*, G, D)
        return linear_call(self.output, pooled.flatten(-2))

    def attention(
        self, tokens: Tensor, mask: Tensor | None = None, *, lengths: Tensor | None = None
    ) -> Tensor:
        """``(*, glimpses, T)``: each glimpse sums to 1 over the real tokens, 0 on padding and on empty rows."""
        return self._weights(tokens, mask, lengths, maps=True)[0]

    def _weights(
        self, tokens: Tensor, mask: Tensor | None, lengths: Tensor | None, maps: bool
    ) -> tuple[Tensor, Tensor]:
        """The weights ``(*, G, T)`` and the zero-padded tokens. Only ``maps`` zeroes the weights of an
        empty row: for pooling, its weights meet only zeroed tokens, and pool exactly 0 anyway."""
        owner = type(self).__name__
        tokens = check_tokens(owner, "tokens", tokens, self.token_dim)
        mask = token_mask(owner, "mask", mask, lengths, tokens.shape[-2])
        if mask is not None:
            check_mask_broadcasts(owner, "mask", mask, tokens.shape[:-2], "the tokens")
        tokens = zero_padding(tokens, mask)
        hidden = F.relu(linear_call(self.score_hidden, tokens))
        hidden = F.dropout(hidden, self.dropout, self.training) if self.dropout else hidden
        scores = linear_call(self.score_out, hidden)  # (*, T, G)
        mask = self.kept_tokens(mask, tokens.shape[:-2], tokens.shape[-2], tokens.device)
        column = None if mask is None else mask.unsqueeze(-1)
        weights = masked_softmax(scores, column, -2, zero_empty=maps).transpose(-1, -2)  # (*, G, T)
        return weights, tokens.expand(*weights.shape[:-2], *tokens.shape[-2:])
