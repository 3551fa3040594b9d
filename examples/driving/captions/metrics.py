"""BLEU-4, METEOR and CIDEr-D as the paper reports them, through pycocoevalcap as the official code does.

Each generated justification is scored against its one reference, both space-split as given (no PTB
tokenizer), and each score is multiplied by 100. METEOR runs pycocoevalcap's Java program, so it needs
the ``java`` command.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence

__all__ = ["CaptionMetricsError", "caption_scores", "require_java"]


class CaptionMetricsError(ValueError):
    """A caption metric that cannot run here (a missing Java runtime or package)."""


def require_java() -> str:
    """The path of ``java``, or an error naming what is missing and how to get it."""
    java = shutil.which("java")
    if java is None:
        raise CaptionMetricsError(
            "METEOR needs Java: the `java` command was not found on PATH. Install a Java runtime "
            "(for example `apt-get install default-jre-headless`) or pass --no-meteor"
        )
    return java


def caption_scores(
    references: Sequence[str], hypotheses: Sequence[str], *, meteor: bool = True
) -> dict[str, float]:
    """Corpus BLEU-4, METEOR and CIDEr-D (x100) of ``hypotheses`` against one reference each."""
    if len(references) != len(hypotheses):
        raise ValueError(f"{len(references)} references for {len(hypotheses)} hypotheses")
    if not references:
        raise ValueError("no sentences to score")
    try:
        from pycocoevalcap.bleu.bleu import Bleu
        from pycocoevalcap.cider.cider import Cider
    except ModuleNotFoundError:
        raise CaptionMetricsError(
            "the caption metrics need pycocoevalcap: pip install 'torch-fusionlib[captions]'"
        ) from None
    # An empty hypothesis would make pycocoevalcap's BLEU fail: score it as one unknown word.
    references_by_id = {index: [reference] for index, reference in enumerate(references)}
    hypotheses_by_id = {index: [hypothesis or "<UNK>"] for index, hypothesis in enumerate(hypotheses)}
    bleu, _ = Bleu(4).compute_score(references_by_id, hypotheses_by_id, verbose=0)
    cider, _ = Cider().compute_score(references_by_id, hypotheses_by_id)
    scores = {"bleu4": 100 * float(bleu[3]), "cider": 100 * float(cider)}
    if meteor:
        require_java()
        from pycocoevalcap.meteor.meteor import Meteor

        value, _ = Meteor().compute_score(references_by_id, hypotheses_by_id)
        scores["meteor"] = 100 * float(value)
    return scores
