"""The archive writer's bytes are pinned: on small fixed trees every volume's SHA-256 and size are those the
writer of the first release produced (and a stored volume is exactly what `tarfile` writes for the same
members), so a faster writer cannot change a published release's hashes, its member order or reuse by hash."""

from __future__ import annotations

import hashlib
import io
import tarfile
from pathlib import Path

from release_roots import release, root

from gsdata.release.archive import CHUNK, write_volume

SIZES = (0, 1, 511, 512, 513, 10_240, CHUNK - 1, CHUNK, CHUNK + 7, 3 * CHUNK + 12_345)
LONG = "deep/" * 22 + "name.jpg"  # over ustar's 100-byte name field: split into prefix and name


def _bytes(seed: str, n: int) -> bytes:
    return hashlib.shake_256(seed.encode()).digest(n) if n else b""


def _tree(base: Path) -> list[tuple[str, Path]]:
    """Incompressible files of awkward sizes (empty, block and chunk edges, several chunks), one long name."""
    files = []
    for i, size in enumerate(SIZES):
        name = LONG if i == 3 else f"subjects/S1/f{i:02d}_{size}.jpg"
        path = base / "src" / f"{i:02d}"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(_bytes(name, size))
        files.append((name, path))
    return files


def _tarfile_bytes(files: list[tuple[str, Path]]) -> bytes:
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w|", format=tarfile.USTAR_FORMAT) as tar:
        for name, path in files:
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode, info.uname, info.gname = path.stat().st_size, 0, 0o644, "", ""
            with open(path, "rb") as fh:
                tar.addfile(info, fh)
    return out.getvalue()


def test_a_stored_volume_is_byte_identical_to_the_first_writer_and_to_tarfile(tmp_path: Path) -> None:
    files = _tree(tmp_path)
    out = tmp_path / "out" / "v.tar"
    out.parent.mkdir()
    written = write_volume(out, files, None)
    data = out.read_bytes()
    assert (written.sha256, written.size) == (hashlib.sha256(data).hexdigest(), len(data))
    assert (written.sha256, written.size) == (
        "259efbbf6553683b5e075c15d757f582a729d6109c6e171296d136d1e14d2602", 6_328_320)
    assert data == _tarfile_bytes(files)
    assert [(m.path, m.size, m.sha256) for m in written.members] == [
        (n, p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest()) for n, p in files]
    assert [p.name for p in out.parent.iterdir()] == ["v.tar"]  # no temporary left beside it


def test_a_compressed_volume_is_byte_identical_to_the_first_writer(tmp_path: Path) -> None:
    files = []
    for i in range(4):
        path = tmp_path / f"c{i}"
        path.write_bytes((f"line {i} " * (300 * (i + 1))).encode())
        files.append((f"subjects/S1/m{i}.json", path))
    written = write_volume(tmp_path / "v.tar.zst", files, 10)
    assert (written.sha256, written.size) == ("a092759065174ebad1c21c2d0f422aa0dd41ff4355da721e8db7e1e48c8ae0c8", 163)


def test_a_release_of_a_fixed_root_has_the_archives_of_the_first_writer(tmp_path: Path) -> None:
    layout = root(tmp_path)
    for i, size in enumerate((0, 700, CHUNK + 3)):
        layout.image("S1", "SEQ1", "cam1", i + 1).write_bytes(_bytes(f"img{i}", size))
    out = release(layout, "v1")
    assert [(a.path, a.size, a.sha256) for a in out.archives] == [
        ("S1/S1__meta.tar.zst", 317, "da5608007f9cc851b5b7571e05629937753bbfbee1eaeb041f6d4df9c9127f60"),
        ("S1/S1__SEQ1__images.tar", 1054720, "23b9f374515e245b7491fda2fc4c9b880cb8eb0190eb43def9e821ce863356d4"),
        ("S1/S1__SEQ2__images.tar", 10240, "5f0d67f05796403e802d2deba80360742e6cdd3e6544fd952f00a4e558d12027"),
        ("S1/S1__SEQ1__audio.tar.zst", 383, "4e7da53ab6590d2f7438f26727224a3df3de33275e5dbb7e006af7aee52ce39b"),
        ("S1/S1__SEQ2__audio.tar.zst", 383, "0f502b7fcce1eeb20d1617c440c47c8c64bc7adb0154775a3213a445ae2fefd0")]
    images = next(a for a in out.archives if a.path == "S1/S1__SEQ1__images.tar")
    assert [(m.path, m.sha256) for m in images.members] == [
        (layout.relative(p), hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(layout.images_root("S1", "SEQ1").rglob("*.jpg"), key=layout.relative)]


def test_a_member_ustar_cannot_name_stops_the_build_and_leaves_no_partial_volume(tmp_path: Path) -> None:
    import pytest

    from gsdata.errors import GsdataError
    from gsdata.release.manifest import read_manifest
    from gsdata.release.verify import verify_release

    layout = root(tmp_path)
    first = release(layout, "v1")
    bad = layout.image("S1", "SEQ2", "cam0", 0).with_name("x" * 120 + ".jpg")  # no ustar prefix split exists
    bad.write_bytes(b"frame")
    with pytest.raises(GsdataError, match=f"{bad}: cannot be archived as 'subjects/S1/.*x{{120}}.jpg'"):
        release(layout, "v1", pack={"reuse": False})
    assert verify_release(layout.release_dir("v1")).ok  # the published build is untouched
    assert [(a.path, a.sha256) for a in first.archives] == [
        (a.path, a.sha256) for a in read_manifest(layout.release_manifest("v1")).archives]
    assert sorted(p.name for p in layout.releases_dir.iterdir()) == ["v1"]  # no staging, no partial volume
