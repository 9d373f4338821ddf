"""`gsdata split`: seeded, stratified, no prompt text in two splits, mismatches left out."""

from __future__ import annotations

from capture.prompts import load_prompts
from capture.split.config import SplitConfig
from capture.split.splits import Candidate, candidates_of, deal, make_splits
from gsdata.records.sequence import SequenceMeta


def _session() -> list[Candidate]:
    prompts = [p for p in load_prompts() if p.category != "free-form"]
    takes = [Candidate(f"T{p.index:03d}", p.text, p.category, 1.0 + (p.index * 37 % 50) / 10) for p in prompts]
    # SA1 read a second time: both takes must land in the same split
    return takes + [Candidate("T001b", prompts[0].text, "SA", 2.0)]


def test_deal_uses_largest_remainder() -> None:
    assert deal(400, (300, 50, 50)) == (300, 50, 50)
    assert deal(2, (300, 50, 50)) == (2, 0, 0)
    assert deal(7, (300, 50, 50)) == (5, 1, 1)
    assert sum(deal(131, (300, 50, 50))) == 131


def test_splits_are_stratified_disjoint_and_seeded() -> None:
    takes = _session()
    s = make_splits((takes, []), SplitConfig(seed=3))
    assert make_splits((takes, []), SplitConfig(seed=3)) == s
    assert make_splits((takes, []), SplitConfig(seed=4)).test != s.test
    # per category by largest remainder: SA 3+0+0 takes, SX 195+33+32, SI 106+18+18
    assert (len(s.train), len(s.val), len(s.test)) == (304, 51, 50)
    text = {c.sequence: c.text for c in takes}
    sets = [set(s.train), set(s.val), set(s.test)]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    texts = [{text[q] for q in split} for split in sets]
    assert not (texts[0] & texts[1] or texts[0] & texts[2] or texts[1] & texts[2])
    assert "T001" in sets[0] and "T001b" in sets[0]
    for category, n in (("SX", 260), ("SI", 142)):
        in_test = sum(1 for q in s.test if s.categories[q] == category)
        assert abs(in_test - n * 50 / 400) <= 1
    assert len(s.avatar) == 30 and set(s.avatar) <= sets[0]
    durations = {c.sequence: c.duration_s for c in takes}
    assert max(durations[q] for q in s.avatar) <= min(durations[q] for q in s.train if q not in s.avatar)


def test_mismatched_and_flagged_takes_are_excluded() -> None:
    ok = {"flagged": False, "score": 0.2}
    align = lambda m: {"mismatch": m, "speech_onset_s": 0.5, "speech_offset_s": 2.0}  # noqa: E731
    def meta(sequence: str, prompt_id: str, text: str, flags: tuple[str, ...] = ()) -> SequenceMeta:
        return SequenceMeta(subject="S1", sequence=sequence, fps=30.0, n_frames=60, cameras=("c0",),
                            prompt_id=prompt_id, text=text, flags=flags)

    takes = [
        ("A", meta("A", "SA1", "She had your dark suit in greasy wash water all year."), align(ok)),
        ("B", meta("B", "SA2", "x y"), align({"flagged": True, "score": 2.0, "reason": "long pause"})),
        ("C", meta("C", "SX3", "x y", ("sync-out-of-tolerance",)), align(ok)),
        ("D", meta("D", "SX4", "x y"), None),
    ]
    eligible, excluded = candidates_of(takes, ("sync-out-of-tolerance",))
    assert [c.sequence for c in eligible] == ["A"] and eligible[0].duration_s == 1.5
    assert {e.sequence: e.reason for e in excluded} == {
        "B": "mismatch: long pause", "C": "flagged: sync-out-of-tolerance", "D": "not aligned"}
    s = make_splits((eligible, excluded), SplitConfig())
    assert s.train == ("A",) and len(s.excluded) == 3
    doc = s.to_json("S1", SplitConfig())
    from gsdata import schema

    schema.validate({"schema": "gsdata/splits@1", **doc}, "splits.json", "splits")
