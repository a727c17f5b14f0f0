"""Word-level instruction tokenizer; the vocabulary is built from the stores' instructions.

Words are lower-cased runs of letters/digits (punctuation dropped). Ids: 0 = <pad>,
1 = <unk>, then the sorted vocabulary, so the same instructions always give the same ids.
The vocabulary travels in every checkpoint; unseen words at inference map to <unk>.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import torch

PAD, UNK = "<pad>", "<unk>"
_WORD = re.compile(r"[a-z0-9]+")


def words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


class WordTokenizer:
    def __init__(self, vocab: list[str]):
        if vocab[:2] != [PAD, UNK]:
            raise ValueError(f"vocabulary must start with {PAD!r}, {UNK!r}, got {vocab[:2]}")
        self.vocab = list(vocab)
        self.ids = {w: i for i, w in enumerate(self.vocab)}

    @classmethod
    def build(cls, instructions: Iterable[str]) -> WordTokenizer:
        found = sorted({w for text in instructions for w in words(text)})
        return cls([PAD, UNK, *found])

    def __len__(self) -> int:
        return len(self.vocab)

    def encode(self, text: str, max_tokens: int) -> torch.Tensor:
        """Ids padded with 0 (or truncated) to max_tokens, as a (max_tokens,) long tensor."""
        ids = [self.ids.get(w, 1) for w in words(text)][:max_tokens]
        return torch.tensor(ids + [0] * (max_tokens - len(ids)), dtype=torch.long)
