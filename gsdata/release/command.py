"""The `gsdata release` command: pack a version (default), or `verify` / `extract` a release folder,
or `keygen` a signing key. Not a DAG step: it reads what the steps wrote."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata import console
from gsdata.registry import Stage
from gsdata.release.config import ReleaseConfig

ACTIONS = ("pack", "verify", "extract", "keygen")


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", nargs="?", choices=ACTIONS, default="pack",
                        help="pack ROOT into ROOT/release/VERSION (default); verify DIR; extract DIR --to ROOT; "
                             "keygen FILE (a new ed25519 signing key seed, mode 0600; prints the public key)")
    parser.add_argument("path", nargs="?", type=Path, metavar="DIR",
                        help="verify / extract: the release folder (ROOT/release/VERSION); keygen: the key file")
    parser.add_argument("--version", dest="release_version", metavar="VERSION", help="pack: the version to write")
    parser.add_argument("--to", type=Path, metavar="ROOT", help="extract: the root to extract into")
    parser.add_argument("--extracted", type=Path, metavar="ROOT", help="verify: check the files of ROOT, extracted "
                        "from DIR (the members of the archives of --parts), instead of the archives")
    parser.add_argument("--public-key", metavar="HEX", help="verify / extract: the trusted ed25519 public key "
                        "(hex, or a file holding it); without it a signature is checked only against the key it names")


def _trusted(args: argparse.Namespace) -> str | None:
    if not args.public_key:
        return None
    path = Path(args.public_key)
    return path.read_text().strip() if path.is_file() else args.public_key.strip()


def _pack(args: argparse.Namespace, config: ReleaseConfig) -> int:
    from gsdata.dataset import open_root
    from gsdata.errors import GsdataError
    from gsdata.release.pack import build_release

    if not args.release_version:
        raise GsdataError("gsdata release: pass --version VERSION (e.g. --version v1)")
    layout = open_root(args.root)
    out = build_release(layout, config, args.release_version)
    for d in out.decisions:
        if d.excluded:
            console.say(f"left out: {d.subject} ({', '.join(d.excluded) if d.parts else 'everything'}): {d.reason}")
    for r in out.removed:
        console.say(f"removed since the previous version: {r['path']} ({r['reason']})")
    reused = sum(1 for a in out.archives if a.reused_from)
    console.summary(f"gsdata release {args.release_version}: {len(out.archives)} archives ({reused} reused), "
                    f"{sum(a.size for a in out.archives) / 1e6:.1f} MB"
                    f"{', signed by ' + out.signed_by if out.signed_by else ''} -> {out.directory}")
    print(out.directory)
    return 0


def _verify(args: argparse.Namespace, config: ReleaseConfig) -> int:
    from gsdata.release.verify import verify_extracted, verify_release

    verdict = (verify_extracted(args.path, args.extracted, config.parts, _trusted(args)) if args.extracted
               else verify_release(args.path, _trusted(args)))
    for problem in verdict.problems:
        print(problem)
    state = "OK" if verdict.ok else f"FAILED ({len(verdict.problems)} problems)"
    what = f"{args.extracted} against {args.path}" if args.extracted else str(args.path)
    console.summary(f"gsdata release verify {what}: {state}: {verdict.archives} archives, {verdict.members} "
                    f"members, {verdict.bytes / 1e6:.1f} MB hashed; {verdict.signed}")
    return 0 if verdict.ok else 1


def _extract(args: argparse.Namespace, config: ReleaseConfig) -> int:
    from gsdata.errors import GsdataError
    from gsdata.release.extract import extract_release

    if args.to is None:
        raise GsdataError("gsdata release extract DIR: pass --to ROOT")
    out = extract_release(args.path, args.to, config.parts, config.max_extract_bytes, _trusted(args))
    console.summary(f"gsdata release extract: {len(out.extracted)} archives extracted ({out.files} files, "
                    f"{out.bytes / 1e6:.1f} MB), {len(out.skipped)} already there, {len(out.refused)} refused -> "
                    f"{args.to}")
    return 1 if out.refused else 0


def _keygen(args: argparse.Namespace) -> int:
    import os

    from nacl.signing import SigningKey

    key = SigningKey.generate()
    fd = os.open(args.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(key.encode().hex() + "\n")
    print(key.verify_key.encode().hex())
    return 0


def _command(args: argparse.Namespace, config: ReleaseConfig) -> int:
    from gsdata.errors import GsdataError

    chosen = [f"--{n}" for n in ("subject", "sequence", "camera") if getattr(args, n, None)]
    if chosen:
        raise GsdataError(f"gsdata release: {', '.join(chosen)} not supported: a release holds every subject "
                          f"its consent allows (choose parts with --parts; leave a subject out in its consent.json)")
    if args.action != "pack" and args.path is None:
        raise GsdataError(f"gsdata release {args.action}: pass the {'key file' if args.action == 'keygen' else 'DIR'}")
    if args.action == "verify":
        return _verify(args, config)
    if args.action == "extract":
        return _extract(args, config)
    if args.action == "keygen":
        return _keygen(args)
    return _pack(args, config)


STAGE = Stage(description="Publish a dataset root as a versioned release (per subject x sequence x part "
              "byte-reproducible tar archives, a SHA-256 manifest signed with ed25519 when a key is configured, "
              "DATASHEET.md and croissant.json), filtered by each subject's consent; and, for users, verify a "
              "release folder or extract it safely into a root.",
              config=ReleaseConfig, add_arguments=_arguments, command=_command)
