"""The release command's typed config."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gsdata.release.parts import PART_NAMES


@dataclass(frozen=True)
class PackConfig:
    """How archives are cut and compressed."""

    split_bytes: int = 4_000_000_000
    """Largest archive (bytes); a part holding more is split into volumes, each a complete tar.
    A single file larger than this gets a volume of its own. 1 MB and up."""
    zstd_level: int = 10
    """zstandard level of the compressed archives (metadata, npz, audio). 1-22."""
    stored_suffixes: tuple[str, ...] = (".png", ".jpg", ".jpeg")
    """File suffixes that do not shrink under zstandard: an archive made only of them is stored
    (plain tar), any other is compressed."""
    reuse: bool = True
    """Link an archive of the previous version when its members are byte-identical, instead of
    packing it again."""


@dataclass(frozen=True)
class DescribeConfig:
    """What the datasheet and the Croissant description say beyond the metadata."""

    url: str = "https://example.org/gsdata-release"
    """Where the release is published (the Croissant `url`)."""
    intended_uses: str = ("Research on multi-view head reconstruction, FLAME tracking, audio-driven facial "
                          "animation and Gaussian head avatars.")
    """The datasheet's intended uses (one paragraph)."""
    out_of_scope_uses: str = ("Identifying or surveilling the captured people, biometric recognition, "
                              "generating content that impersonates them, any use the subject's licence forbids.")
    """The datasheet's out-of-scope uses (one paragraph)."""
    maintainer: str = "the capture lab"
    """Who maintains the release and answers to withdrawal requests."""


@dataclass(frozen=True)
class ReleaseConfig:
    """`gsdata release`: which parts go in, how they are packed, signed and described."""

    name: str = "gsdata-dataset"
    """Dataset name written in the manifest, datasheet and Croissant description."""
    parts: tuple[str, ...] = PART_NAMES
    """Parts to release (pack) or to extract, e.g. images_ds2,tracking (default: all): meta, images,
    images_ds2, images_ds4, mattes, audio, alignment, calibration, captures, landmarks, tracking,
    gaussianavatars, splits, avatar."""
    previous: str = ""
    """The version whose archives are reused and whose contents are compared ('' = the newest other
    version under ROOT/release, if any)."""
    signing_key: Path | None = None
    """File with an ed25519 private key seed (64 hex digits); when set the manifest is signed
    (manifest.json.sig)."""
    max_extract_bytes: int = 2_000_000_000_000
    """extract: most bytes one run may write (a hostile manifest cannot fill the disk)."""
    pack: PackConfig = field(default_factory=PackConfig)
    """How archives are cut and compressed."""
    describe: DescribeConfig = field(default_factory=DescribeConfig)
    """What the datasheet and the Croissant description say beyond the metadata."""
