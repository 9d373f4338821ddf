"""Byte-reproducible POSIX (ustar) tar volumes, written and read as streams (an archive is never held
in memory): sorted members, mtime 0, uid / gid 0, no owner names, mode 0644, no extended headers;
optionally one zstandard frame around the whole tar."""

from __future__ import annotations

import hashlib
import os
import tarfile
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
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
    (via a temporary name, renamed when complete); zstd_level None stores it uncompressed.

    The ustar headers come from tarfile; the data is copied here in 1 MiB chunks, each hashed for its
    member and (as archive bytes) for the volume in the same pass, so every byte is read once."""
    import zstandard

    tmp = out.with_name(f".{out.name}.partial")
    members: list[Member] = []
    buffers = (memoryview(bytearray(CHUNK)), memoryview(bytearray(CHUNK)))
    with open(tmp, "wb") as raw, ThreadPoolExecutor(1) as pool:
        sink = HashingWriter(raw)
        stream = (zstandard.ZstdCompressor(level=zstd_level, write_checksum=True).stream_writer(sink, closefd=False)
                  if zstd_level is not None else sink)
        offset = 0
        for name, src in files:
            member, length = _add(stream, name, src, buffers, pool)
            members.append(member)
            offset += length
        end = 2 * _BLOCK + (-(offset + 2 * _BLOCK) % _RECORD)  # what tarfile writes on close
        stream.write(bytes(end))
        if stream is not sink:
            stream.close()
        raw.flush()
        os.fsync(raw.fileno())
    os.replace(tmp, out)
    return Written(sink.size, sink.sha.hexdigest(), tuple(members))


def _add(stream: HashingWriter, name: str, src: Path, buffers: tuple[memoryview, memoryview],
         pool: ThreadPoolExecutor) -> tuple[Member, int]:
    """Header, data and padding of one member; (the member, tar bytes written). The member's hash runs on
    `pool` while this thread writes (and hashes, as archive bytes) the same chunk: hashlib releases the
    GIL, so the two hashes share the cores; with two buffers a read waits only for the hash of the chunk
    before last."""
    with open(src, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            header = _info(name, size).tobuf(tarfile.USTAR_FORMAT, "utf-8", "strict")
        except ValueError as exc:  # a name ustar cannot hold
            raise GsdataError(f"{src}: cannot be archived as {name!r}: {exc}") from exc
        stream.write(header)
        sha = hashlib.sha256()
        pending: list[Future | None] = [None, None]
        left, i = size, 0
        while left:
            slot = i % 2
            if pending[slot] is not None:
                pending[slot].result()  # type: ignore[union-attr]
            n = fh.readinto(buffers[slot][:min(CHUNK, left)])
            if not n:
                raise GsdataError(f"{src}: shrank while it was being archived ({size - left} of {size} bytes)")
            chunk = buffers[slot][:n]
            pending[slot] = pool.submit(sha.update, chunk)  # one worker: chunks are hashed in order
            stream.write(chunk)
            left -= n
            i += 1
        for job in pending:
            if job is not None:
                job.result()
        if fh.read(1):
            raise GsdataError(f"{src}: grew while it was being archived (beyond {size} bytes)")
    pad = -size % _BLOCK
    stream.write(bytes(pad))
    return Member(name, size, sha.hexdigest()), len(header) + size + pad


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
