"""Training one model on one seed, and what it is measured by: accuracy, and the attention mass it puts
on the region the question is about."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .data import Batch
from .models import VQAModel


def fit(
    model: VQAModel, train: Batch, *, epochs: int, seed: int, batch_size: int = 64, lr: float = 3e-3
) -> None:
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    for _ in range(epochs):
        for rows in torch.randperm(len(train), generator=generator).split(batch_size):
            part = train.take(rows)
            logits = model(part.regions, part.region_mask, part.words, part.word_mask)
            loss = F.cross_entropy(logits, part.answers)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()


@torch.no_grad()
def evaluate(model: VQAModel, test: Batch) -> dict[str, float | None]:
    """Test accuracy, and the mean attention weight on the asked-about region (``None``: no attention)."""
    model.eval()
    logits = model(test.regions, test.region_mask, test.words, test.word_mask)
    accuracy = (logits.argmax(-1) == test.answers).float().mean().item()
    where = model.where(test.regions, test.region_mask, test.words, test.word_mask)
    mass = None if where is None else where[torch.arange(len(test)), test.target].mean().item()
    return {"accuracy": accuracy, "target_mass": mass}
