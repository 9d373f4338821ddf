"""Release packing on tiny hand-made roots: reproducible tars, compression choice, volumes, reuse,
consent, the synthetic-tracking refusal, signatures and the Croissant description."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import pytest
from release_roots import consent, manifest, release, root

from gsdata import schema
from gsdata.errors import GsdataError
from gsdata.release.verify import verify_release


def test_archives_are_byte_reproducible_posix_tars(tmp_path: Path) -> None:
    layout = root(tmp_path)
    first = release(layout, "v1")
    (layout.root / "subjects/S1/rig.json").touch()  # a new mtime must not change a byte
    second = release(layout, "v2", pack={"reuse": False})
    assert [(a.path, a.sha256) for a in first.archives] == [(a.path, a.sha256) for a in second.archives]
    assert not any(a.reused_from for a in second.archives)
    stored = layout.release_dir("v2") / "S1/S1__SEQ1__images.tar"
    with tarfile.open(stored) as tar:
        infos = tar.getmembers()
    assert [i.name for i in infos] == sorted(i.name for i in infos)
    assert {(i.mtime, i.uid, i.gid, i.uname, i.gname, i.mode, i.pax_headers.__len__()) for i in infos} == {
        (0, 0, 0, "", "", 0o644, 0)}
    assert stored.read_bytes()[257:263] == b"ustar\x00"  # POSIX ustar magic, no GNU or pax extensions


def test_compressed_where_it_pays_and_split_below_the_limit(tmp_path: Path) -> None:
    layout = root(tmp_path)
    for i in range(6):
        path = layout.image("S1", "SEQ1", "cam0", i + 1)
        path.write_bytes(bytes([i]) * 30_000)
    out = release(layout, "v1", pack={"split_bytes": 80_000})
    kinds = {a.path: a.compression for a in out.archives}
    assert kinds["S1/S1__SEQ1__audio.tar.zst"] == "zstd" and kinds["S1/S1__SEQ2__images.tar"] == "none"
    vols = [a for a in out.archives if a.part == "images" and a.sequence == "SEQ1"]
    assert len(vols) > 1 and all(a.size < 80_000 and a.volumes == len(vols) for a in vols)
    assert sorted(m.path for a in vols for m in a.members) == sorted(
        layout.relative(p) for p in layout.images_root("S1", "SEQ1").rglob("*.jpg"))
    audio = layout.release_dir("v1") / "S1/S1__SEQ1__audio.tar.zst"
    assert audio.stat().st_size < layout.audio_speech("S1", "SEQ1").stat().st_size / 4
    assert verify_release(layout.release_dir("v1")).ok


def test_unchanged_archives_are_reused_and_changed_ones_packed(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    layout.image("S1", "SEQ2", "cam1", 0).write_text("changed")
    out = release(layout, "v2")
    reused = {a.path: a.reused_from for a in out.archives}
    assert reused["S1/S1__SEQ1__images.tar"] == "v1" and reused["S1/S1__SEQ2__images.tar"] is None
    old, new = (layout.release_dir(v) / "S1/S1__SEQ1__images.tar" for v in ("v1", "v2"))
    assert old.stat().st_ino == new.stat().st_ino
    assert verify_release(layout.release_dir("v2")).ok and manifest(layout, "v2")["previous"] == "v1"


def test_consent_filters_subjects_and_parts_and_a_withdrawal_is_listed(tmp_path: Path) -> None:
    layout = root(tmp_path)
    release(layout, "v1")
    doc = manifest(layout, "v1")
    assert doc["subjects"] == ["S1"] and not any(a["subject"] == "S2" for a in doc["archives"])
    assert doc["excluded"][0]["subject"] == "S2" and "no consent record" in doc["excluded"][0]["reason"]
    consent(layout, "S1", status="withdrawn")
    consent(layout, "S2", parts=("audio",))
    release(layout, "v2")
    doc = manifest(layout, "v2")
    assert {a["part"] for a in doc["archives"]} == {"audio"} and doc["subjects"] == ["S2"]
    removed = {r["path"]: r["reason"] for r in doc["removed"]}
    assert removed["S1/S1__SEQ1__images.tar"] == "consent withdrawn" and len(removed) == 5
    assert "Removed since v1: S1/S1__SEQ1__images.tar (consent withdrawn)" in (
        layout.release_datasheet("v2").read_text())
    consent(layout, "S2", until="2026-12-16")
    with pytest.raises(GsdataError, match="nothing to release: consent leaves out .*S2: consent expired on 2026-12-16"):
        release(layout, "v3")


def test_roots_with_synthetic_ground_truth_tracking_are_refused(tmp_path: Path) -> None:
    layout = root(tmp_path)
    schema.write(layout.tracking_manifest("S1", "SEQ1"), "tracking-manifest", {
        "subject": "S1", "sequence": "SEQ1", "flame_version": "synthetic", "source": "synthetic-ground-truth",
        "n_frames": 1, "files": []})
    with pytest.raises(GsdataError, match="tracking/manifest.json: tracking is the synthetic rig's ground truth"):
        release(layout, "v1")
    assert not layout.release_dir("v1").exists()


def test_signed_manifest_is_checked_by_verify(tmp_path: Path) -> None:
    from nacl.signing import SigningKey

    layout = root(tmp_path)
    key = SigningKey.generate()
    (tmp_path / "key").write_text(key.encode().hex())
    out = release(layout, "v1", signing_key=tmp_path / "key")
    public = key.verify_key.encode().hex()
    assert out.signed_by == public
    directory = layout.release_dir("v1")
    assert verify_release(directory, public).ok
    other = SigningKey.generate().verify_key.encode().hex()
    assert any("not the trusted key" in p for p in verify_release(directory, other).problems)
    path = directory / "manifest.json"
    path.write_text(path.read_text().replace('"name": "gsdata-dataset"', '"name": "gsdata-datasex"'))
    assert any("signature does not match" in p for p in verify_release(directory).problems)


def test_croissant_description_validates_and_lists_every_archive(tmp_path: Path) -> None:
    from gsdata.release.croissant import validate_croissant

    layout = root(tmp_path)
    out = release(layout, "v1")
    path = layout.release_croissant("v1")
    assert validate_croissant(path) == []
    doc = json.loads(path.read_text())
    objects = {d["@id"]: d["sha256"] for d in doc["distribution"] if d["@type"] == "cr:FileObject"}
    assert objects == {a.path: a.sha256 for a in out.archives} and doc["version"] == "1.0.0"
    doc["recordSet"][0]["field"][0]["source"]["fileSet"] = {"@id": "no-such-files"}
    path.write_text(json.dumps(doc))
    with pytest.raises(GsdataError, match="(?s)croissant.json: not valid Croissant.*no-such-files"):
        validate_croissant(path)


def test_member_hashes_of_files_spanning_several_chunks(tmp_path: Path) -> None:
    import hashlib
    import os

    layout = root(tmp_path)
    big = layout.image("S1", "SEQ1", "cam0", 7)
    big.write_bytes(os.urandom(3 * (1 << 20) + 12345))  # four 1 MiB chunks, the last partial
    out = release(layout, "v1")
    member = next(m for a in out.archives for m in a.members if m.path == layout.relative(big))
    assert member.sha256 == hashlib.sha256(big.read_bytes()).hexdigest() and member.size == big.stat().st_size
    assert verify_release(layout.release_dir("v1")).ok


def test_cli_keygen_signs_and_verify_checks_the_trusted_key(tmp_path: Path) -> None:
    from conftest import run_cli

    layout = root(tmp_path)
    rc, out, err = run_cli("release", "--root", str(layout.root), "--version", "v1", "--subject", "S1")
    assert rc == 1 and "--subject not supported" in err
    rc, public, err = run_cli("release", "keygen", str(tmp_path / "key"))
    assert rc == 0 and (tmp_path / "key").stat().st_mode & 0o077 == 0, err
    rc, _, err = run_cli("release", "--root", str(layout.root), "--version", "v1", "--signing-key",
                         str(tmp_path / "key"), "-q")
    assert rc == 0, err
    rc, out, err = run_cli("release", "verify", str(layout.release_dir("v1")), "--public-key", public.strip())
    assert rc == 0 and "signed by the trusted key" in err, out + err
    rc, out, _ = run_cli("release", "verify", str(layout.release_dir("v1")), "--public-key", "00" * 32)
    assert rc == 1 and "not the trusted key" in out


def test_a_broken_consent_record_leaves_its_subject_out_naming_the_file_and_field(tmp_path: Path) -> None:
    layout = root(tmp_path)
    layout.consent_file("S2").write_text(json.dumps({"schema": "gsdata/consent@1", "subject": "S2",
                                                     "status": "maybe", "parts": ["all"], "licence": "x",
                                                     "recorded": "2026-01-01"}))
    release(layout, "v1")
    excluded = {e["subject"]: e["reason"] for e in manifest(layout, "v1")["excluded"]}
    assert "unreadable consent record" in excluded["S2"] and "S2/consent.json: status" in excluded["S2"]
