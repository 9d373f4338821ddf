"""Byte-reproducible POSIX (ustar) tar volumes, written and read as streams (an archive is never held
in memory): sorted members, mtime 0, uid / gid 0, no owner names, mode 0644, no extended headers;
optionally one zstandard frame around the whole tar."""

from __future__ import annotations

import hashlib
import os
import tarfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from gsdata.errors import GsdataError

CHUNK = 1 << 20
_BLOCK = 512
_RECORD = 20 * _BLOCK


class HashingWriter:
    """A write-only stream that hashes and counts what passes through to `sink`."""

    def __init__(self, sink: BinaryIO):
        self.sink = sink
        self.sha = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes) -> int:
        self.sink.write(data)
        self.sha.update(data)
        self.size += len(data)
        return len(data)

    def flush(self) -> None:
        self.sink.flush()


class HashingReader:
    """A read-only stream that hashes and counts what is read from `source`."""

    def __init__(self, source: BinaryIO):
        self.source = source
        self.sha = hashlib.sha256()
        self.size = 0

    def read(self, n: int = -1) -> bytes:
        data = self.source.read(n)
        self.sha.update(data)
        self.size += len(data)
        return data

    def drain(self) -> None:
        while self.read(CHUNK):
            pass


@dataclass(frozen=True)
class Member:
    """A file inside an archive: its root-relative path, size and SHA-256."""

    path: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Written:
    """An archive volume as written: its size, SHA-256 and members in order."""

    size: int
    sha256: str
    members: tuple[Member, ...]


def tar_bytes(sizes: list[int]) -> int:
    """Size of the plain tar holding files of these sizes (header + padded data each, end blocks,
    padded to a whole record), as tarfile writes it."""
    body = sum(_BLOCK + -(-s // _BLOCK) * _BLOCK for s in sizes) + 2 * _BLOCK
    return -(-body // _RECORD) * _RECORD


def _info(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    info.type = tarfile.REGTYPE
    return info


def write_volume(out: Path, files: list[tuple[str, Path]], zstd_level: int | None) -> Written:
    """Write `files` ((member name, source path), in the order given) as one tar volume at `out`
    (via a temporary name, renamed when complete); zstd_level None stores it uncompressed."""
    import zstandard

    tmp = out.with_name(f".{out.name}.partial")
    members: list[Member] = []
    with open(tmp, "wb") as raw:
        sink = HashingWriter(raw)
        stream = (zstandard.ZstdCompressor(level=zstd_level, write_checksum=True).stream_writer(sink, closefd=False)
                  if zstd_level is not None else sink)
        with tarfile.open(fileobj=stream, mode="w|", format=tarfile.USTAR_FORMAT) as tar:  # type: ignore[arg-type]
            for name, src in files:
                members.append(_add(tar, name, src))
        if stream is not sink:
            stream.close()
        raw.flush()
        os.fsync(raw.fileno())
    os.replace(tmp, out)
    return Written(sink.size, sink.sha.hexdigest(), tuple(members))


def _add(tar: tarfile.TarFile, name: str, src: Path) -> Member:
    with open(src, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        reader = HashingReader(fh)
        try:
            tar.addfile(_info(name, size), reader)  # type: ignore[arg-type]
        except ValueError as exc:  # a name ustar cannot hold
            raise GsdataError(f"{src}: cannot be archived as {name!r}: {exc}") from exc
        except OSError as exc:
            raise GsdataError(f"{src}: changed while it was being archived ({exc})") from exc
    return Member(name, size, reader.sha.hexdigest())


def hash_file(path: Path) -> tuple[int, str]:
    """(size, SHA-256) of a file, read in chunks."""
    with open(path, "rb") as fh:
        reader = HashingReader(fh)
        reader.drain()
    return reader.size, reader.sha.hexdigest()


@contextmanager
def read_volume(path: Path, compressed: bool) -> Iterator[tuple[HashingReader, tarfile.TarFile]]:
    """A volume opened as a stream: (the raw reader, whose hash covers every byte once drained; the tar
    stream, to iterate once in order)."""
    import zstandard

    with open(path, "rb") as fh:
        raw = HashingReader(fh)
        source = (zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True, closefd=False)
                  if compressed else raw)
        with tarfile.open(fileobj=source, mode="r|") as tar:  # type: ignore[arg-type]
            yield raw, tar


def copy_member(tar: tarfile.TarFile, info: tarfile.TarInfo, sink: BinaryIO | None) -> str:
    """Stream one member's bytes into `sink` (None: only hash them); returns their SHA-256."""
    sha = hashlib.sha256()
    src = tar.extractfile(info)
    if src is None:
        raise GsdataError(f"{info.name}: not a regular file")
    while chunk := src.read(CHUNK):
        sha.update(chunk)
        if sink is not None:
            sink.write(chunk)
    return sha.hexdigest()
