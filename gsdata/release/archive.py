"""Byte-reproducible POSIX (ustar) tar volumes, written and read as streams (an archive is never held
in memory): sorted members, mtime 0, uid / gid 0, no owner names, mode 0644, no extended headers;
optionally one zstandard frame around the whole tar."""

from __future__ import annotations

import hashlib
import os
import tarfile
from collections.abc import Iterator
from concurrent import futures
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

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


def member_bytes(size: int) -> int:
    """Tar bytes of one member of `size` bytes: its header and its data padded to whole blocks."""
    return _BLOCK + -(-size // _BLOCK) * _BLOCK


def tar_bytes(body: int) -> int:
    """Size of the plain tar whose members take `body` bytes (see member_bytes): the end blocks added and
    the whole padded to a whole record, as tarfile writes it."""
    return -(-(body + 2 * _BLOCK) // _RECORD) * _RECORD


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
    (via a temporary name, renamed once complete and durable); zstd_level None stores it uncompressed."""
    with VolumeWriter() as writer:
        return writer.volume(out, files, zstd_level)


class VolumeWriter:
    """Writes tar volumes one after another, each read, written and hashed in one pass.

    The tar stream (ustar headers from tarfile, data read straight from the sources, padding) is assembled
    in BUFFER-sized buffers, read by this thread. Each full buffer goes to three workers at once: one writes
    it (or compresses and writes it), one hashes its members' bytes, one (for a stored tar) the archive's;
    file io, hashlib on big buffers and zstandard release the GIL, so the reads, writes and both hashes run on
    all cores at once, from memory: no byte is read twice, nor copied but into the buffer and out. A
    finished volume's fsync and rename to its name run on a fourth worker while the next volume is packed;
    leaving the context waits for them and raises their errors, so every volume returned is then complete
    and durable. On an error the volume being written is removed: no partial file is left."""

    def __init__(self) -> None:
        self._buffers = [memoryview(bytearray(BUFFER)) for _ in range(_IN_FLIGHT)]
        self._pending: list[list[Future]] = [[] for _ in range(_IN_FLIGHT)]
        self._syncs: list[Future] = []

    def __enter__(self) -> VolumeWriter:
        self._writes, self._members, self._archive, self._sync = (ThreadPoolExecutor(1) for _ in range(4))
        return self  # each worker alone on its queue: writes and hash updates keep their order

    def __exit__(self, exc_type: object, *_: object) -> None:
        for pool in (self._writes, self._members, self._archive, self._sync):
            pool.shutdown(wait=True)
        if exc_type is None:
            self._reap(0)

    def volume(self, out: Path, files: list[tuple[str, Path]], zstd_level: int | None) -> Written:
        """Write one volume; its bytes are all written when this returns, its fsync and rename may still run."""
        import zstandard

        tmp = out.with_name(f".{out.name}.partial")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            raw = open(fd, "wb", buffering=0, closefd=False)
            sink: _Stored | _Compressed = _Stored(raw, self._writes, self._archive)
            if zstd_level is not None:
                hashed = HashingWriter(raw)
                compressor = zstandard.ZstdCompressor(level=zstd_level, write_checksum=True)
                sink = _Compressed(hashed, compressor.stream_writer(hashed, closefd=False), self._writes)
            stream = _TarStream(sink, self)
            members = [stream.add(name, src) for name, src in files]
            stream.finish()
            self._wait_all()
            size, sha = sink.close()
        except BaseException:
            futures.wait([job for jobs in self._pending for job in jobs])  # their errors are this one's echo
            self._pending = [[] for _ in range(_IN_FLIGHT)]
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        self._reap(_SYNC_BACKLOG - 1)
        self._syncs.append(self._sync.submit(_make_durable, fd, tmp, out))
        return Written(size, sha, tuple(Member(n, s, h.hexdigest()) for n, s, h in members))

    def hand_off(self, slot: int, jobs: list[Future], pieces: list[tuple[Any, memoryview]]) -> None:
        """Buffer `slot` is busy until `jobs` and the hashes of `pieces` (queued here, in order) are done."""
        if pieces:
            jobs.append(self._members.submit(_update, pieces))
        self._pending[slot] = jobs

    def buffer(self, slot: int) -> memoryview:
        """Buffer `slot` once nothing is still hashing or writing it."""
        for job in self._pending[slot]:
            job.result()
        self._pending[slot] = []
        return self._buffers[slot]

    def _reap(self, keep: int) -> None:
        """Wait until at most `keep` volumes are still being made durable; raise the first failure."""
        while self._syncs and (self._syncs[0].done() or len(self._syncs) > keep):
            self._syncs.pop(0).result()

    def _wait_all(self) -> None:
        for slot in range(_IN_FLIGHT):
            self.buffer(slot)


BUFFER = 4 << 20
"""Bytes of tar stream assembled before they are written and hashed."""
_IN_FLIGHT = 3
"""Buffers in use at once: one being filled while the others are written and hashed."""
_SYNC_BACKLOG = 2
"""Finished volumes whose fsync may wait at once (each holds a descriptor and dirty pages)."""


def _make_durable(fd: int, tmp: Path, out: Path) -> None:
    try:
        os.fsync(fd)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        os.close(fd)
    os.replace(tmp, out)


class _Stored:
    """Archive bytes are the tar bytes: written and hashed on two workers."""

    def __init__(self, raw: BinaryIO, writes: ThreadPoolExecutor, hashes: ThreadPoolExecutor):
        self.raw, self.writes, self.hashes = raw, writes, hashes
        self.sha = hashlib.sha256()
        self.size = 0

    def put(self, view: memoryview) -> list[Future]:
        self.size += len(view)
        return [self.hashes.submit(self.sha.update, view), self.writes.submit(_write_all, self.raw, view)]

    def close(self) -> tuple[int, str]:
        return self.size, self.sha.hexdigest()


class _Compressed:
    """Archive bytes are one zstandard frame of the tar bytes, hashed as the compressor writes them."""

    def __init__(self, sink: HashingWriter, compressor: Any, writes: ThreadPoolExecutor):
        self.sink, self.compressor, self.writes = sink, compressor, writes

    def put(self, view: memoryview) -> list[Future]:
        return [self.writes.submit(self.compressor.write, view)]

    def close(self) -> tuple[int, str]:
        self.compressor.close()
        return self.sink.size, self.sink.sha.hexdigest()


def _write_all(raw: BinaryIO, view: memoryview) -> None:
    while view:
        view = view[raw.write(view):]


class _TarStream:
    """The tar bytes of one volume, assembled into the writer's buffers in turn."""

    def __init__(self, sink: _Stored | _Compressed, writer: VolumeWriter):
        self.sink, self.writer = sink, writer
        self.slot = 0
        self.buf = writer.buffer(0)
        self.fill = 0
        self.offset = 0  # tar bytes flushed before this buffer
        self.pieces: list[tuple[Any, memoryview]] = []  # (member hash, its bytes in this buffer)

    def add(self, name: str, src: Path) -> tuple[str, int, Any]:
        """Header, data and padding of one member: (name, size, its hash object, complete once flushed)."""
        with open(src, "rb", buffering=0) as fh:
            size = os.fstat(fh.fileno()).st_size
            try:
                header = _info(name, size).tobuf(tarfile.USTAR_FORMAT, "utf-8", "strict")
            except ValueError as exc:  # a name ustar cannot hold
                raise GsdataError(f"{src}: cannot be archived as {name!r}: {exc}") from exc
            self._put(header)
            sha = hashlib.sha256()
            left = size
            while left:
                room = self._room()[:left]
                n = fh.readinto(room)
                if not n:
                    raise GsdataError(f"{src}: shrank while it was being archived ({size - left} of {size} bytes)")
                self.pieces.append((sha, room[:n]))
                self.fill += n
                left -= n
            if fh.read(1):
                raise GsdataError(f"{src}: grew while it was being archived (beyond {size} bytes)")
        self._put(bytes(-size % _BLOCK))
        return name, size, sha

    def finish(self) -> None:
        """The end blocks and the padding to a whole record, as tarfile writes them on close; flush."""
        body = self.offset + self.fill
        self._put(bytes(tar_bytes(body) - body))
        self._flush()

    def _room(self) -> memoryview:
        if self.fill == len(self.buf):
            self._flush()
        return self.buf[self.fill:]

    def _put(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            room = self._room()
            n = min(len(room), len(view))
            room[:n] = view[:n]
            self.fill += n
            view = view[n:]

    def _flush(self) -> None:
        if not self.fill:
            return
        self.writer.hand_off(self.slot, self.sink.put(self.buf[:self.fill]), self.pieces)
        self.offset += self.fill
        self.slot = (self.slot + 1) % _IN_FLIGHT
        self.buf, self.fill, self.pieces = self.writer.buffer(self.slot), 0, []


def _update(pieces: list[tuple[Any, memoryview]]) -> None:
    for sha, data in pieces:
        sha.update(data)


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
