"""Avatar / train / val / test lists of one subject's takes (`gsdata split`).

Deterministic for a seed: takes reading the same prompt text form one group that goes to
one split whole (no prompt text in two splits); within each prompt category the groups are
shuffled and dealt to train / val / test in the configured proportion (the paper's
300 / 50 / 50) by largest remainder. The avatar stage gets the shortest train takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.prompts import CATEGORIES, PromptCorpusError, normalise_words, prompt_by_id
from capture.split.config import SplitConfig


@dataclass(frozen=True)
class Candidate:
    sequence: str
    text: str
    category: str
    duration_s: float
    """Trimmed speech duration (the avatar stage wants short takes)."""


@dataclass(frozen=True)
class Excluded:
    sequence: str
    reason: str


@dataclass(frozen=True)
class Splits:
    avatar: tuple[str, ...]
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    excluded: tuple[Excluded, ...]
    categories: dict[str, str]

    def to_json(self, subject: str, config: SplitConfig) -> dict:
        return {"subject": subject, "seed": config.seed, "avatar": list(self.avatar), "train": list(self.train),
                "val": list(self.val), "test": list(self.test),
                "excluded": [{"sequence": e.sequence, "reason": e.reason} for e in self.excluded],
                "categories": dict(sorted(self.categories.items())),
                "proportions": [config.train_parts, config.val_parts, config.test_parts]}


def _category(prompt_id: str | None) -> str:
    if not prompt_id:
        return "free-form"
    try:
        return prompt_by_id(prompt_id).category
    except PromptCorpusError:
        return "free-form"


def candidates_of(takes: list[tuple[str, dict, dict | None]], exclude_flags: tuple[str, ...]
                  ) -> tuple[list[Candidate], list[Excluded]]:
    """(sequence, SequenceMeta, alignment.json body or None) per take -> eligible takes and
    those left out with the reason."""
    eligible: list[Candidate] = []
    excluded: list[Excluded] = []
    for sequence, meta, alignment in sorted(takes, key=lambda t: t[0]):
        flags = [f for f in meta.flags if f in exclude_flags]
        if alignment is None:
            excluded.append(Excluded(sequence, "not aligned"))
        elif alignment["mismatch"]["flagged"]:
            excluded.append(Excluded(sequence, f"mismatch: {alignment['mismatch'].get('reason', '')}".rstrip(": ")))
        elif flags:
            excluded.append(Excluded(sequence, f"flagged: {', '.join(flags)}"))
        elif not meta.text:
            excluded.append(Excluded(sequence, "no prompt text"))
        else:
            duration = alignment["speech_offset_s"] - alignment["speech_onset_s"]
            eligible.append(Candidate(sequence, meta.text, _category(meta.prompt_id), duration))
    return eligible, excluded


def deal(n: int, parts: tuple[int, ...]) -> tuple[int, ...]:
    """``n`` items shared in proportion to ``parts`` by largest remainder (ties to the first)."""
    total = sum(parts)
    if total <= 0:
        raise ValueError(f"split proportions must have a positive sum, got {parts}")
    exact = [n * p / total for p in parts]
    counts = [int(np.floor(e)) for e in exact]
    order = sorted(range(len(parts)), key=lambda k: (-(exact[k] - counts[k]), k))
    for k in order[: n - sum(counts)]:
        counts[k] += 1
    return tuple(counts)


def make_splits(found: tuple[list[Candidate], list[Excluded]], config: SplitConfig) -> Splits:
    eligible, excluded = found
    groups: dict[tuple[str, ...], list[Candidate]] = {}
    for c in eligible:
        groups.setdefault(normalise_words(c.text), []).append(c)
    lists: tuple[list[str], list[str], list[str]] = ([], [], [])
    order = list(CATEGORIES) + sorted({c.category for c in eligible} - set(CATEGORIES))
    for index, category in enumerate(order):
        keys = sorted(k for k, g in groups.items() if g[0].category == category)
        rng = np.random.default_rng([config.seed, index])
        keys = [keys[i] for i in rng.permutation(len(keys))]
        counts = deal(len(keys), (config.train_parts, config.val_parts, config.test_parts))
        start = 0
        for target, count in zip(lists, counts):
            for key in keys[start:start + count]:
                target.extend(c.sequence for c in groups[key])
            start += count
    train = sorted(lists[0])
    by_name = {c.sequence: c for c in eligible}
    rank = np.random.default_rng([config.seed, len(order)]).permutation(len(train))
    shortest = sorted(range(len(train)), key=lambda i: (round(by_name[train[i]].duration_s, 3), rank[i]))
    avatar = sorted(train[i] for i in shortest[: config.avatar_count])
    return Splits(tuple(avatar), tuple(train), tuple(sorted(lists[1])), tuple(sorted(lists[2])),
                  tuple(excluded), {c.sequence: c.category for c in eligible})
