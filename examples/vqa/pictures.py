"""Where each attention model looks, for a few test questions: its weight on every region, the region
the question is about outlined."""

from __future__ import annotations

from pathlib import Path

import torch

from .data import MAX_REGIONS, Batch
from .models import VQAModel


def draw_attention(models: dict[str, VQAModel], test: Batch, path: Path, questions: int = 4) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    attending = {name: model for name, model in models.items() if name != "mean pooling + BLOCK"}
    figure, axes = plt.subplots(len(attending), questions, figsize=(3.0 * questions, 2.2 * len(attending)),
                                sharey=True, squeeze=False)  # fmt: skip
    part = test.take(torch.arange(questions))
    for row, (name, model) in enumerate(attending.items()):
        model.eval()
        with torch.no_grad():
            where = model.where(part.regions, part.region_mask, part.words, part.word_mask)
        if where is None:  # a model that does not attend has no row here
            continue
        for column in range(questions):
            axis = axes[row, column]
            count = int(part.region_mask[column].sum())
            weights = where[column, :count].numpy()
            colours = ["tab:orange" if r == int(part.target[column]) else "tab:blue" for r in range(count)]
            axis.bar(range(count), weights, color=colours)
            axis.set_xlim(-0.6, MAX_REGIONS - 0.4)
            axis.set_ylim(0, 1)
            axis.set_xticks(range(count))
            if row == 0:
                axis.set_title(f"{count} regions, {int(part.word_mask[column].sum())} words", fontsize=9)
            if row == len(attending) - 1:
                axis.set_xlabel(f"region (question {column + 1})")
            if column == 0:
                axis.set_ylabel(f"{name}\nweight", fontsize=8)
    figure.suptitle("Attention over the regions; orange: the region the question asks about", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
