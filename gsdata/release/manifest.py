"""The release manifest (schema ``release-manifest``) as typed records, and its ed25519 signature."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsdata import atomic, schema
from gsdata.errors import GsdataError


@dataclass(frozen=True)
class MemberEntry:
    """A file inside an archive and where it came from."""

    path: str
    size: int
    sha256: str
    step: str | None
    code_version: str | None


@dataclass(frozen=True)
class ArchiveEntry:
    """One archive volume of the release."""

    path: str
    size: int
    sha256: str
    compression: str
    subject: str
    sequence: str | None
    part: str
    volume: int
    volumes: int
    reused_from: str | None
    members: tuple[MemberEntry, ...]

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> ArchiveEntry:
        return cls(**{**doc, "members": tuple(MemberEntry(**m) for m in doc["members"])})

    def to_json(self) -> dict[str, Any]:
        # vars, not asdict: asdict deep-copies every member only for it to be replaced here
        return {**vars(self), "members": [dict(vars(m)) for m in self.members]}


@dataclass(frozen=True)
class FileEntry:
    """A file of the release beside the archives."""

    path: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    """A whole release manifest: the archives and side files typed, the rest as written."""

    version: str
    archives: tuple[ArchiveEntry, ...]
    files: tuple[FileEntry, ...]
    doc: dict[str, Any]


def read_manifest(path: Path) -> Manifest:
    """A manifest.json, validated against its schema (errors name the file and field)."""
    doc = schema.read(path, "release-manifest")
    return Manifest(doc["version"], tuple(ArchiveEntry.from_json(a) for a in doc["archives"]),
                    tuple(FileEntry(**f) for f in doc["files"]), doc)


def write_manifest(path: Path, body: dict[str, Any]) -> bytes:
    """Validate and write the manifest atomically; returns the bytes written (what a signature signs)."""
    doc = {"schema": str(schema.current("release-manifest")), **body}
    schema.validate(doc, path, expect="release-manifest")
    data = (json.dumps(doc, indent=1) + "\n").encode()
    atomic.write_bytes(path, data)
    return data


def load_signing_key(path: Path) -> Any:
    """An ed25519 signing key from a file holding its 32-byte seed as 64 hex digits."""
    from nacl.signing import SigningKey

    try:
        seed = bytes.fromhex(Path(path).read_text().strip())
    except (OSError, ValueError) as exc:
        raise GsdataError(f"{path}: cannot read an ed25519 key seed (64 hex digits): {exc}") from exc
    if len(seed) != 32:
        raise GsdataError(f"{path}: an ed25519 key seed is 32 bytes (64 hex digits), found {len(seed)} bytes")
    return SigningKey(seed)


def sign(data: bytes, key_file: Path, out: Path) -> str:
    """Write the detached signature of `data` to `out`; returns the public key (hex)."""
    key = load_signing_key(key_file)
    public = key.verify_key.encode().hex()
    sig = {"algorithm": "ed25519", "public_key": public, "signature": key.sign(data).signature.hex()}
    atomic.write_text(out, json.dumps(sig, indent=1) + "\n")
    return public


def check_signature(data: bytes, sig_file: Path, trusted: str | None) -> str:
    """'' when the signature in `sig_file` is a valid ed25519 signature of `data` by the trusted public key
    (hex; None: the key the file names), else what is wrong."""
    from nacl.exceptions import BadSignatureError
    from nacl.signing import VerifyKey

    try:
        sig = json.loads(sig_file.read_text())
        public = trusted or sig["public_key"]
        if trusted and sig.get("public_key") != trusted:
            return f"{sig_file.name}: signed by key {sig.get('public_key')}, not the trusted key {trusted}"
        VerifyKey(bytes.fromhex(public)).verify(data, bytes.fromhex(sig["signature"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"{sig_file.name}: unreadable signature ({exc})"
    except BadSignatureError:
        return f"{sig_file.name}: the signature does not match manifest.json (it was changed after signing)"
    return ""
