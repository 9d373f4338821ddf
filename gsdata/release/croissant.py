"""croissant.json: the release as an MLCommons Croissant 1.0 JSON-LD description, built with and
validated by `mlcroissant` (offline: it resolves nothing over the network)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gsdata.errors import GsdataError
from gsdata.release.config import ReleaseConfig

_ENCODING = {"none": "application/x-tar", "zstd": "application/zstd"}
_MEDIA = {"images": ("image/jpeg", "*.jpg"), "images_ds2": ("image/jpeg", "*.jpg"),
          "images_ds4": ("image/jpeg", "*.jpg"), "mattes": ("image/png", "*.png"), "audio": ("audio/wav", "*.wav")}
"""Parts described as record sets (one record per file), with their files' type and pattern."""


def croissant(config: ReleaseConfig, body: dict[str, Any]) -> dict[str, Any]:
    """The JSON-LD document of a release whose manifest body is `body`."""
    import mlcroissant as mlc

    ctx = mlc.Context()
    files: list[Any] = [mlc.FileObject(ctx=ctx, id=a["path"], name=a["path"], content_url=a["path"],
                                       encoding_formats=[_ENCODING[a["compression"]]], sha256=a["sha256"],
                                       content_size=f"{a['size']} B") for a in body["archives"]]
    records = []
    for part in sorted({a["part"] for a in body["archives"]}):
        inside = [a["path"] for a in body["archives"] if a["part"] == part]
        fmt, pattern = _MEDIA.get(part, ("application/octet-stream", "*"))
        files.append(mlc.FileSet(ctx=ctx, id=f"{part}-files", name=f"{part}-files", contained_in=inside,
                                 encoding_formats=[fmt], includes=[pattern]))
        if part in _MEDIA:
            records.append(_record_set(mlc, ctx, part, fmt))
    licences = sorted(set(body["licences"].values())) or ["unspecified"]
    meta = mlc.Metadata(ctx=ctx, name=config.name, description=config.describe.intended_uses, license=licences,
                        url=config.describe.url, version=semver(body["version"]), date_published=body["created"][:10],
                        cite_as=f"{config.name} {body['version']}", distribution=files, record_sets=records)
    return meta.to_json()


def semver(version: str) -> str:
    """A release version as Croissant wants it (MAJOR.MINOR.PATCH): 'v2' -> '2.0.0', 'v1.1' -> '1.1.0';
    anything else is kept as it is (mlcroissant then warns)."""
    numbers = version.removeprefix("v").split(".")
    if 1 <= len(numbers) <= 3 and all(n.isdigit() for n in numbers):
        return ".".join(numbers + ["0"] * (3 - len(numbers)))
    return version


def _record_set(mlc: Any, ctx: Any, part: str, fmt: str) -> Any:
    def field(name: str, dtype: Any, prop: Any, regex: str | None = None) -> Any:
        source = mlc.Source(ctx=ctx, file_set=f"{part}-files", extract=mlc.Extract(file_property=prop),
                            transforms=[mlc.Transform(regex=regex)] if regex else [])
        return mlc.Field(ctx=ctx, id=f"{part}/{name}", name=name, data_types=[dtype], source=source)

    content = mlc.DataType.IMAGE_OBJECT if fmt.startswith("image") else mlc.DataType.AUDIO_OBJECT
    path = r"^.*subjects/([^/]+)/sequences/([^/]+)/"
    fields = [field("content", content, mlc.FileProperty.content),
              field("path", mlc.DataType.TEXT, mlc.FileProperty.fullpath),
              field("subject", mlc.DataType.TEXT, mlc.FileProperty.fullpath, path + ".*$"),
              field("sequence", mlc.DataType.TEXT, mlc.FileProperty.fullpath, r"^.*sequences/([^/]+)/.*$")]
    if fmt.startswith("image"):
        fields.append(field("camera", mlc.DataType.TEXT, mlc.FileProperty.fullpath, r"^.*/([^/]+)/[0-9]+\.[a-z]+$"))
    return mlc.RecordSet(ctx=ctx, id=part, name=part, fields=fields)


def validate_croissant(path: Path) -> list[str]:
    """Load the file with mlcroissant; raises GsdataError naming the file and every error; returns the warnings."""
    import mlcroissant as mlc

    try:
        dataset = mlc.Dataset(jsonld=str(path))
    except mlc.ValidationError as exc:
        raise GsdataError(f"{path}: not valid Croissant: {exc}") from exc
    except (json.JSONDecodeError, OSError) as exc:
        raise GsdataError(f"{path}: cannot be read as JSON-LD: {exc}") from exc
    return [str(w) for w in dataset.metadata.ctx.issues.warnings]
