"""Words to token ids and back, as the BDD-X preprocessing (Kim et al.) builds them.

Ids 0-3 are ``<NULL>`` (padding), ``<START>``, ``<END>`` and ``<UNK>``; then the training split's words,
most frequent first. A sentence becomes ``MAX_WORDS + 2`` ids: ``<START>``, its words, ``<END>``, then
``<NULL>`` padding. Decoding drops the trailing ``<END>``/``<NULL>`` tokens only, as the official metric
code does (a word after an early ``<END>`` is kept).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .grammar import MAX_WORDS

__all__ = ["END", "NULL", "SPECIAL", "START", "TOKENS", "UNK", "Vocabulary", "tokenize"]

SPECIAL = ("<NULL>", "<START>", "<END>", "<UNK>")
NULL, START, END, UNK = range(len(SPECIAL))
TOKENS = MAX_WORDS + 2


def tokenize(sentence: str) -> list[str]:
    """Lower case, ``&`` as ``and``, punctuation and brackets as spaces, then split on whitespace."""
    text = sentence.lower().replace("&", " and ")
    return re.sub(r"[^a-z0-9' ]+", " ", text).split()


@dataclass(frozen=True)
class Vocabulary:
    """The id of each word is its position in ``words`` (the four special tokens first)."""

    words: tuple[str, ...]

    @classmethod
    def build(cls, sentences: Iterable[str]) -> Vocabulary:
        counts = Counter(word for sentence in sentences for word in tokenize(sentence))
        ranked = sorted(counts, key=lambda word: (-counts[word], word))
        return cls((*SPECIAL, *ranked))

    def __len__(self) -> int:
        return len(self.words)

    def encode(self, sentence: str) -> np.ndarray:
        """``(TOKENS,)`` int64: ``<START>``, the words (unknown ones as ``<UNK>``), ``<END>``, padding."""
        words = tokenize(sentence)
        if len(words) > MAX_WORDS:
            raise ValueError(f"sentences have at most {MAX_WORDS} words, got {len(words)}: {sentence!r}")
        index = {word: position for position, word in enumerate(self.words)}
        ids = [START, *(index.get(word, UNK) for word in words), END]
        return np.array(ids + [NULL] * (TOKENS - len(ids)), dtype=np.int64)

    def decode(self, ids: Sequence[int] | np.ndarray) -> str:
        """Words of ``ids``, a leading ``<START>`` and the trailing ``<END>``/``<NULL>`` tokens dropped."""
        tokens = [int(token) for token in ids]
        if tokens and tokens[0] == START:
            tokens = tokens[1:]
        while tokens and tokens[-1] in (NULL, END):
            tokens.pop()
        return " ".join(self.words[token] for token in tokens)
