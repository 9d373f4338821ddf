"""verify names every missing, extra or corrupt file; extract refuses hostile archives and writes nothing
outside its target; it resumes and is idempotent."""

from __future__ import annotations

import hashlib
import io
import os
import tarfile
from pathlib import Path

import pytest
from release_roots import release, root

from gsdata.release.extract import extract_release
from gsdata.release.manifest import write_manifest
from gsdata.release.parts import PART_NAMES
from gsdata.release.verify import verify_extracted, verify_release

LIMIT = 10**9


def flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def test_verify_names_corrupt_missing_and_extra_files(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    directory = layout.release_dir("v1")
    assert verify_release(directory).ok
    flip(directory / "S1/S1__SEQ1__images.tar", 512)  # the first byte of the first member
    flip(directory / "DATASHEET.md", 3)
    (directory / "S1/S1__SEQ2__audio.tar.zst").unlink()
    (directory / "S1/stray.bin").write_bytes(b"x")
    problems = verify_release(directory).problems
    assert any(p.startswith("corrupt: S1/S1__SEQ1__images.tar: member subjects/S1/sequences/SEQ1/images/cam0/")
               for p in problems)
    assert any(p.startswith("corrupt: S1/S1__SEQ1__images.tar: ") and "the manifest says" in p for p in problems)
    assert any(p.startswith("corrupt: DATASHEET.md: SHA-256") for p in problems)
    assert "missing: S1/S1__SEQ2__audio.tar.zst" in problems
    assert "extra: S1/stray.bin (not in the manifest)" in problems


def test_verify_of_an_extracted_root_names_a_changed_or_missing_file(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    target = tmp_path / "out"
    extract_release(layout.release_dir("v1"), target, ("images", "audio"), LIMIT)
    assert verify_extracted(layout.release_dir("v1"), target, ("images", "audio")).ok
    flip(target / "subjects/S1/sequences/SEQ1/audio/speech_16k.wav", 100)
    (target / "subjects/S1/sequences/SEQ2/images/cam0/00000.jpg").unlink()
    problems = sorted(verify_extracted(layout.release_dir("v1"), target, ("images", "audio")).problems)
    assert problems[0].startswith("corrupt: subjects/S1/sequences/SEQ1/audio/speech_16k.wav: SHA-256")
    assert problems[1:] == ["missing: subjects/S1/sequences/SEQ2/images/cam0/00000.jpg"]
    assert any(p.startswith("missing: subjects/S1/rig.json")
               for p in verify_extracted(layout.release_dir("v1"), target, ("meta",)).problems)


def test_verify_names_an_archive_whose_compressed_bytes_are_damaged(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    path = layout.release_dir("v1") / "S1/S1__meta.tar.zst"
    flip(path, path.stat().st_size // 2)
    problems = verify_release(layout.release_dir("v1")).problems
    assert problems and all(p.startswith("corrupt: S1/S1__meta.tar.zst") for p in problems)


def test_extract_round_trip_is_idempotent_and_resumes(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    target = tmp_path / "out"
    first = extract_release(layout.release_dir("v1"), target, PART_NAMES, LIMIT)
    assert first.refused == [] and len(first.extracted) == 5
    for rel in ("subjects/S1/sequences/SEQ2/images/cam1/00000.jpg", "subjects/S1/sequences/SEQ1/audio/speech_16k.wav"):
        assert (target / rel).read_bytes() == (layout.root / rel).read_bytes()
    assert not (target / "subjects/S2").exists()
    again = extract_release(layout.release_dir("v1"), target, PART_NAMES, LIMIT)
    assert again.extracted == [] and len(again.skipped) == 5
    (target / "subjects/S1/sequences/SEQ1/audio/speech_16k.wav").unlink()  # as if killed mid-archive
    resumed = extract_release(layout.release_dir("v1"), target, PART_NAMES, LIMIT)
    assert resumed.extracted == ["S1/S1__SEQ1__audio.tar.zst"]
    only = extract_release(layout.release_dir("v1"), tmp_path / "only", ("audio",), LIMIT)
    assert sorted(only.extracted) == ["S1/S1__SEQ1__audio.tar.zst", "S1/S1__SEQ2__audio.tar.zst"]


def _hostile_release(directory: Path, entries: list[tarfile.TarInfo], listed: list[tuple[str, bytes]]) -> None:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.GNU_FORMAT) as tar:
        for info in entries:
            data = b"owned\n" if info.isreg() else None
            if data is not None:
                info.size = len(data)
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    archive = buffer.getvalue()
    (directory / "S1").mkdir(parents=True)
    (directory / "S1/evil.tar").write_bytes(archive)
    members = [{"path": p, "size": len(d), "sha256": hashlib.sha256(d).hexdigest(), "step": None,
                "code_version": None} for p, d in listed]
    write_manifest(directory / "manifest.json", {
        "name": "x", "version": "v1", "created": "2026-12-17T00:00:00+00:00", "gsdata_version": "0", "previous": None,
        "dataset_format_version": 1, "parts": ["meta"], "subjects": ["S1"], "licences": {}, "excluded": [],
        "removed": [], "files": [], "dropped_frames": [],
        "archives": [{"path": "S1/evil.tar", "size": len(archive), "sha256": hashlib.sha256(archive).hexdigest(),
                      "compression": "none", "subject": "S1", "sequence": None, "part": "meta", "volume": 1,
                      "volumes": 1, "reused_from": None, "members": members}]})


def _entry(name: str, kind: bytes = tarfile.REGTYPE, link: str = "") -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, link
    return info


@pytest.mark.parametrize(("entry", "reason"), [
    (_entry("../escaped.txt"), "'..'"),
    (_entry("/tmp/gsdata-absolute-escape.txt"), "an absolute path"),
    (_entry("subjects/S1/etc", tarfile.SYMTYPE, "/etc"), "not a regular file"),
    (_entry("subjects/S1/passwd", tarfile.LNKTYPE, "/etc/passwd"), "not a regular file"),
    (_entry("subjects/S1/null", tarfile.CHRTYPE), "not a regular file"),
])
def test_extract_refuses_a_hostile_archive_naming_the_member(tmp_path: Path, entry: tarfile.TarInfo,
                                                             reason: str) -> None:
    # the manifest lists only a benign name (and the hostile archive's true hash): the stream is what is checked
    directory = tmp_path / "release"
    _hostile_release(directory, [_entry("subjects/S1/ok.txt"), entry], [("subjects/S1/ok.txt", b"owned\n")])
    target = tmp_path / "inside" / "root"
    out = extract_release(directory, target, ("meta",), LIMIT)
    assert len(out.refused) == 1 and f"member {entry.name!r}" in out.refused[0] and reason in out.refused[0]
    assert not (target / "subjects").exists()  # nothing of a refused archive is published
    assert not (tmp_path / "inside" / "escaped.txt").exists() and not Path("/tmp/gsdata-absolute-escape.txt").exists()
    assert not (target / ".gsdata/extract/staging").exists() or not any((target / ".gsdata/extract/staging").iterdir())


def test_extract_refuses_unsafe_names_listed_by_the_manifest_before_reading(tmp_path: Path) -> None:
    directory = tmp_path / "release"
    _hostile_release(directory, [_entry("../escaped.txt")], [("../escaped.txt", b"owned\n")])
    out = extract_release(directory, tmp_path / "root", ("meta",), LIMIT)
    assert out.refused and "member '../escaped.txt'" in out.refused[0]
    assert not (tmp_path / "escaped.txt").exists()


def test_extract_does_not_follow_a_link_in_the_target_out_of_it(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    target = tmp_path / "out"
    outside = tmp_path / "outside"
    outside.mkdir()
    (target / "subjects").mkdir(parents=True)
    os.symlink(outside, target / "subjects" / "S1")
    out = extract_release(layout.release_dir("v1"), target, PART_NAMES, LIMIT)
    assert len(out.refused) == 5 and all("leads outside" in r for r in out.refused)
    assert list(outside.iterdir()) == []


def test_extract_keeps_to_its_size_limit(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    with pytest.raises(Exception, match="exceeds the limit of 100"):
        extract_release(layout.release_dir("v1"), tmp_path / "out", PART_NAMES, 100)
