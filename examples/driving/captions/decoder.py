"""The attention LSTM that writes a justification, as the official ``AttnDecoderRNN`` (hidden 64).

Axis legend: ``b`` batch, ``s`` attended time slots (20), ``f`` feature size, ``v`` vocabulary.

At each step, the previous word's embedding and the previous hidden state score the ``s`` slots
(``Linear(2·64 → s)``, a softmax: location-based attention, in the manner of the PyTorch seq2seq
tutorial); the context is the weighted sum of the slot features; ``[embedding; context]`` goes through
``Linear → ReLU`` into one LSTM step, whose hidden state gives the next word's log-probabilities. As in
the official code, the attention logits are not masked: padded slots carry zeroed features.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .vocabulary import START

__all__ = ["AttentionDecoder"]


class AttentionDecoder(nn.Module):
    """Shape: features ``(b, s, f)``; tokens ``(b, T)`` -> log-probabilities ``(b, T - 1, v)``."""

    def __init__(self, vocabulary_size: int, feature_dim: int, *, slots: int = 20, hidden: int = 64) -> None:
        super().__init__()
        self.embedding = nn.Embedding(vocabulary_size, hidden)
        self.attention = nn.Linear(2 * hidden, slots)
        self.combine = nn.Linear(hidden + feature_dim, hidden)
        self.cell = nn.LSTMCell(hidden, hidden)
        self.out = nn.Linear(hidden, vocabulary_size)
        self.hidden = hidden

    def step(
        self, word: Tensor, state: tuple[Tensor, Tensor], features: Tensor
    ) -> tuple[Tensor, tuple[Tensor, Tensor], Tensor]:
        """One word: ``(b,)`` ids -> ``(b, v)`` log-probabilities, the new state, ``(b, s)`` attention."""
        embedded = self.embedding(word)
        weights = torch.softmax(self.attention(torch.cat([embedded, state[0]], dim=-1)), dim=-1)
        context = torch.einsum("bs,bsf->bf", weights, features)
        hidden, cell = self.cell(torch.relu(self.combine(torch.cat([embedded, context], dim=-1))), state)
        return torch.log_softmax(self.out(hidden), dim=-1), (hidden, cell), weights

    def initial_state(self, features: Tensor) -> tuple[Tensor, Tensor]:
        zeros = features.new_zeros(features.shape[0], self.hidden)
        return zeros, zeros.clone()

    def forward(self, features: Tensor, tokens: Tensor) -> Tensor:
        """Teacher forcing: token ``t`` is fed to predict token ``t + 1``."""
        state = self.initial_state(features)
        steps = []
        for position in range(tokens.shape[1] - 1):
            logp, state, _ = self.step(tokens[:, position], state, features)
            steps.append(logp)
        return torch.stack(steps, dim=1)

    @torch.no_grad()
    def generate(
        self,
        features: Tensor,
        steps: int = 30,
        temperature: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Decode ``steps`` words from ``<START>`` (no early stop, as the official code): greedy at
        ``temperature`` 0, else sampled from ``softmax(logp / temperature)``. Returns ids ``(b, steps)``
        and the attention ``(b, steps, s)``."""
        state = self.initial_state(features)
        word = torch.full((features.shape[0],), START, dtype=torch.long, device=features.device)
        words, attention = [], []
        for _ in range(steps):
            logp, state, weights = self.step(word, state, features)
            if temperature > 0:
                word = torch.multinomial(torch.softmax(logp / temperature, dim=-1), 1, generator=generator)[
                    :, 0
                ]
            else:
                word = logp.argmax(dim=-1)
            words.append(word)
            attention.append(weights)
        return torch.stack(words, dim=1), torch.stack(attention, dim=1)
