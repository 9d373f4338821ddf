"""`make demo`: the canonical flow on the synthetic rig, ending in a report.

    gsdata synth-rig OUT --cameras 4 --sentences 3 --seed 0 --faults all --first-subject 4
    gsdata ingest OUT/recording --root OUT/data --keep-going
    gsdata run all --root OUT/data --keep-going      (OUT/data/gsdata.toml: [track.model] flame_dir = "OUT/flame")
    gsdata eval --root OUT/data --gt OUT/ground_truth --stage all --json
    gsdata animate --root OUT/data --subject S4 --audio SPEECH.wav -o OUT/animation/S4_SEQ.mp4 --strip ...

The demo films subject 4 (the paper numbers its subjects 1-6), so `make train SUBJECT=4` trains it. Once its
speech model is trained, `gsdata animate` drives it with the recorded speech of a sentence it did not train on.

Each command runs as a user would run it, its progress lines streamed to the terminal and kept
in OUT/logs/. A command whose input does not exist is recorded as skipped and the flow goes on with what
can still run; the report (OUT/report.md and OUT/report.json) says which commands ran, what they
printed last, and the eval metrics; `gsdata report` then writes OUT/data/reports/index.html.

OUT is reused: a recording made with the same rig settings is kept, and the DAG skips every step
that is still fresh; when no step ran and the code is the one the last demo ran (OUT/report.json keeps its
fingerprint), the last eval and animation are kept too, so a second demo on an unchanged checkout takes
seconds. --fresh starts over.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO

from gsdata import schema
from gsdata.dataset import now_iso
from gsdata.errors import SchemaError
from gsdata.layout import Layout

DEMO_SUBJECT = 4
"""The subject the demo films, numbered as the paper numbers its subjects: `make train SUBJECT=4` trains it."""
ANIMATION_DIR = "animation"
"""OUT/animation: the held-out sentence's mp4 and its frame strip."""


@dataclass
class CommandResult:
    """One command of the flow and what became of it."""

    name: str
    argv: list[str]
    status: str
    """'ok', 'failed' or 'skipped' (its input does not exist)."""
    seconds: float = 0.0
    returncode: int | None = None
    tail: list[str] = field(default_factory=list)


def _gsdata() -> str:
    exe = Path(sys.executable).with_name("gsdata")
    return str(exe) if exe.exists() else "gsdata"


def _stream(pipe: IO[str], log: IO[str], echo: IO[str] | None, keep: list[str]) -> None:
    for line in pipe:
        log.write(line)
        log.flush()
        keep.append(line)
        if echo is not None:
            echo.write(line)
            echo.flush()


def _stop_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM the command's process group (a running step cleans up its staging), then SIGKILL what is
    left of it: a leader that ignored the signal, or pool workers that outlived it."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def run_command(name: str, argv: list[str], log_dir: Path, echo: bool = True) -> tuple[CommandResult, str]:
    """Run `gsdata ARGV`: its stderr (progress, warnings, summary) goes to the terminal as it comes and to
    LOG_DIR/NAME.log; its stdout (machine output) to the log only, and is returned."""
    start = time.monotonic()
    out_lines: list[str] = []
    err_lines: list[str] = []
    with open(log_dir / f"{name}.log", "w") as log:
        # its own process group, so that the command's pool workers go with it if the demo is stopped
        proc = subprocess.Popen([_gsdata(), *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                bufsize=1, start_new_session=True)
        try:
            err = threading.Thread(target=_stream, args=(proc.stderr, log, sys.stderr if echo else None, err_lines))
            err.start()
            _stream(proc.stdout, log, None, out_lines)
            err.join()
            returncode = proc.wait()
        except BaseException:
            _stop_group(proc)
            raise
    seconds = time.monotonic() - start
    stderr = "".join(err_lines)
    status = "ok" if returncode == 0 else "failed"
    tail = [line for line in stderr.strip().splitlines() if line.strip()][-5:]
    return CommandResult(name, ["gsdata", *argv], status, round(seconds, 2), returncode, tail), "".join(out_lines)


DAG_SUMMARY = re.compile(r"^gsdata run \S+: (\d+) ran, \d+ fresh, (\d+) failed")
"""The summary line `gsdata run` and `gsdata ingest` end with."""
CODE_PACKAGES = ("gsdata", "capture", "tracking", "training", "synth", "schemas")
"""The packages whose sources the demo's fingerprint covers (what eval and animate run)."""


def ran_nothing(result: CommandResult) -> bool:
    """Whether a DAG command finished with every step fresh (its summary says 0 ran, 0 failed)."""
    found = [m for m in map(DAG_SUMMARY.match, result.tail) if m]
    return result.status == "ok" and bool(found) and found[-1].groups() == ("0", "0")


def code_fingerprint(top: Path | None = None) -> str:
    """SHA-256 over the repository packages' Python and schema sources (under `top`, default this checkout):
    another checkout, another fingerprint."""
    top = Path(__file__).resolve().parent.parent if top is None else top
    sha = hashlib.sha256()
    for package in CODE_PACKAGES:
        for path in sorted((top / package).rglob("*")):
            if path.suffix in (".py", ".json") and "__pycache__" not in path.parts:
                sha.update(str(path.relative_to(top)).encode() + b"\0" + path.read_bytes())
    return sha.hexdigest()


def previous_report(out: Path, fingerprint: str) -> dict | None:
    """The last demo's report.json when it was made by the same code, else None."""
    try:
        report = json.loads((out / "report.json").read_text())
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and report.get("code") == fingerprint else None


def kept_animation(out: Path, previous: dict | None) -> dict | None:
    """The last demo's animation, when it made one and its files are still there."""
    animation = (previous or {}).get("animation") or {}
    if "video" in animation and all((out / animation[k]).is_file() for k in ("video", "strip")):
        return animation
    return None


def recording_matches(out: Path, cameras: int, sentences: int, seed: int, faults: str,
                      subject: int = DEMO_SUBJECT) -> bool:
    """Whether OUT already holds a synthetic recording made with these settings (synth-rig.json)."""
    try:
        config = json.loads((out / "synth-rig.json").read_text())["config"]
    except (OSError, ValueError, KeyError):
        return False
    wanted = {"cameras": cameras, "sentences": sentences, "seed": seed, "faults": faults, "first_subject": subject}
    return (out / "recording").is_dir() and all(config.get(k) == v for k, v in wanted.items())


def flow_commands(out: Path, cameras: int, sentences: int, seed: int, faults: str, subject: int = DEMO_SUBJECT,
                  sets: tuple[str, ...] = ()) -> list[tuple[str, list[str], Path | None]]:
    """The demo's commands: (name, gsdata arguments, the path it needs, or None)."""
    recording, data, gt = out / "recording", out / "data", out / "ground_truth"
    return [
        ("synth-rig", ["synth-rig", str(out), "--cameras", str(cameras), "--sentences", str(sentences),
                       "--seed", str(seed), "--faults", faults, "--first-subject", str(subject), "--force"], None),
        ("ingest", ["ingest", str(recording), "--root", str(data), "--keep-going"], recording),
        ("run", ["run", "all", "--root", str(data), "--keep-going", *(a for s in sets for a in ("--set", s))],
         data),
        ("eval", ["eval", "--root", str(data), "--gt", str(gt), "--stage", "all", "--json"], gt),
    ]


def pin_head_model(data: Path, flame_dir: Path) -> None:
    """Name the synthetic rig's head model in the root's gsdata.toml ([track.model] flame_dir), as a user names
    FLAME there: then every later command on the root (status, report, view, `make train`) reads the config the
    demo ran with, where a --set on `run` alone left them seeing every tracking step as stale."""
    import tomllib

    import tomli_w

    from gsdata import atomic

    path = Layout(data).root_config
    try:
        config = tomllib.loads(path.read_text()) if path.is_file() else {}
    except tomllib.TOMLDecodeError as exc:
        raise SystemExit(f"gsdata demo: {path}: not valid TOML ({exc}); fix or remove it") from exc
    model = config.setdefault("track", {}).setdefault("model", {})
    if model.get("flame_dir") != str(flame_dir):
        model["flame_dir"] = str(flame_dir)
        atomic.write_text(path, tomli_w.dumps(config))


def held_out_sentence(splits: dict) -> tuple[str, str] | None:
    """The sequence to animate and how it relates to training: the test split's first, else the val split's,
    else one the splits left out, else (a few sentences leave none out) the train split's first, said so."""
    for key in ("test", "val"):
        if splits.get(key):
            return splits[key][0], f"{key} split"
    for excluded in splits.get("excluded", []):
        return excluded["sequence"], f"in no split: {excluded['reason']}"
    if splits.get("train"):
        return splits["train"][0], "train split: every sentence trained the model, none is held out"
    return None


def animate_held_out(out: Path, data: Path, subject: str, logs: Path) -> dict:
    """`gsdata animate` on the recorded speech of a sentence the subject's speech model did not train on: the mp4
    and a frame strip under OUT/animation, or the reason there are none."""
    layout = Layout(data)
    report = layout.report("speech", subject)
    if not report.is_file():
        return {"reason": f"no speech model of {subject}: the speech step did not run or failed "
                          f"(`gsdata status speech --failed --root {data}`)"}
    try:
        speech = schema.read(report, "stage-report")
        if speech["metrics"].get("trained") is False:
            return {"reason": "; ".join(speech.get("warnings") or [f"no speech model of {subject} was trained"])}
        splits = schema.read(layout.splits_file(subject), "splits")
    except SchemaError as exc:
        return {"reason": str(exc)}
    picked = held_out_sentence(splits)
    if picked is None:
        return {"reason": f"{layout.splits_file(subject)} lists no sequence"}
    sequence, held_out = picked
    name = f"{subject}_{sequence}"
    video, strip = out / ANIMATION_DIR / f"{name}.mp4", out / ANIMATION_DIR / f"{name}_strip.png"
    argv = ["animate", "--root", str(data), "--subject", subject,
            "--audio", str(layout.audio_speech(subject, sequence)), "-o", str(video), "--strip", str(strip)]
    print(f"gsdata demo: {' '.join(['gsdata', *argv])}", file=sys.stderr, flush=True)
    result, _ = run_command("animate", argv, logs)
    found = {"subject": subject, "sequence": sequence, "held_out": held_out, "command": asdict(result)}
    if result.status != "ok":
        return {**found, "reason": f"gsdata animate {result.status}: {(result.tail or [''])[-1]}"}
    return {**found, "video": str(video.relative_to(out)), "strip": str(strip.relative_to(out))}


def demo(out: Path, cameras: int, sentences: int, seed: int, faults: str, fresh: bool = False,
         sets: tuple[str, ...] = (), subject: int = DEMO_SUBJECT) -> dict:
    out = out.absolute()
    if fresh and out.exists():
        shutil.rmtree(out)
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    recording, data = out / "recording", out / "data"
    flow = flow_commands(out, cameras, sentences, seed, faults, subject, sets)
    fingerprint = code_fingerprint()
    previous = previous_report(out, fingerprint)
    unchanged = previous is not None  # no step has run since the last demo of this code
    results: list[CommandResult] = []
    metrics: dict = {}
    for name, argv, needs in flow:
        if needs is not None and not needs.exists():
            unchanged = False
            results.append(CommandResult(name, ["gsdata", *argv], "skipped",
                                         tail=[f"{needs} does not exist (an earlier command did not make it)"]))
            continue
        if name == "synth-rig" and recording_matches(out, cameras, sentences, seed, faults, subject):
            results.append(CommandResult(name, ["gsdata", *argv], "ok", tail=[f"reused {recording} (same settings; "
                                                                               "make demo FRESH=1 starts over)"]))
            print(f"gsdata demo: {results[-1].tail[0]}", file=sys.stderr, flush=True)
            continue
        if name == "eval" and unchanged and previous.get("eval"):
            metrics = previous["eval"]
            results.append(CommandResult(name, ["gsdata", *argv], "ok", tail=[
                f"kept the last eval ({out / 'report.json'}): no step ran since, and the code is the same"]))
            print(f"gsdata demo: {results[-1].tail[0]}", file=sys.stderr, flush=True)
            continue
        if name == "run":
            pin_head_model(data, out / "flame")
        print(f"gsdata demo: {' '.join(['gsdata', *argv])}", file=sys.stderr, flush=True)
        result, stdout = run_command(name, argv, logs, echo=name != "eval")
        results.append(result)
        if name == "synth-rig" or (name in ("ingest", "run") and not ran_nothing(result)):
            unchanged = False
        if name == "eval" and result.status == "ok":
            metrics = json.loads(stdout or "{}")
    pictures = sorted(str(p.relative_to(out)) for p in out.glob("preview/*.png"))
    pictures += sorted(str(p.relative_to(out)) for p in data.glob("reports/*/*.png")) if data.exists() else []
    animation = (kept_animation(out, previous) if unchanged else None) or (
        animate_held_out(out, data, f"S{subject}", logs) if data.exists() else {"reason": f"{data} does not exist"})
    html = None
    if data.exists():
        result, stdout = run_command("report", ["report", str(data)], logs)
        html = stdout.strip() if result.status == "ok" else None
    report = {"created": now_iso(), "out": str(out), "code": fingerprint,
              "commands": [asdict(r) for r in results], "eval": metrics, "pictures": pictures,
              "missing": [r.name for r in results if r.status == "skipped"], "html": html,
              "animation": animation}
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(render_markdown(report))
    return report


def render_markdown(report: dict) -> str:
    lines = ["# gsdata demo report", "", f"Created {report['created']} in `{report['out']}`.", "",
             "| command | status | seconds | last words |", "|---|---|---|---|"]
    for c in report["commands"]:
        last = (c["tail"][-1] if c["tail"] else "").replace("|", "\\|")
        lines.append(f"| `{' '.join(c['argv'][:2])}` | {c['status']} | {c['seconds']} | {last} |")
    lines += ["", "## Eval metrics", ""]
    if report["eval"]:
        for stage, body in report["eval"].items():
            lines.append(f"- **{stage}**: " + ", ".join(f"{k} = {v}" for k, v in body["metrics"].items()))
    else:
        lines.append("No stage could be evaluated yet.")
    if report["missing"]:
        lines += ["", "Not run (their input is missing): " + ", ".join(report["missing"])]
    if report.get("html"):
        lines += ["", f"The HTML report: [{report['html']}]({report['html']})"]
    lines += ["", "## Speech animation", "", *_animation_lines(report.get("animation") or {})]
    if report["pictures"]:
        lines += ["", "## Pictures", ""]
        lines += [f"![{Path(p).stem}]({p})" for p in report["pictures"]]
    return "\n".join(lines) + "\n"


def _animation_lines(animation: dict) -> list[str]:
    if "video" not in animation:
        return [f"No animation: {animation.get('reason', 'not attempted')}."]
    who = f"{animation['subject']} {animation['sequence']}"
    return [f"{who} ({animation['held_out']}), its recorded speech driving the speech model (`gsdata animate`):", "",
            f"![{who} frame strip]({animation['strip']})", "",
            f"[{who} video with its audio (mp4)]({animation['video']})"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gsdata.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (reused: fresh steps are skipped)")
    p.add_argument("--fresh", action="store_true", help="delete the output folder first and start over")
    p.add_argument("--cameras", type=int, default=4, help="cameras of the synthetic rig (the CI rig's: 4; the "
                   "paper's: 16)")
    p.add_argument("--sentences", type=int, default=3, help="TIMIT sentences spoken (the paper's demo: 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the synthetic rig")
    p.add_argument("--faults", default="all", help="faults to inject ('all', 'none' or a list)")
    p.add_argument("--subject", type=int, default=DEMO_SUBJECT,
                   help="number of the subject filmed (S<n>; `make train SUBJECT=<n>` trains it)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="STEP.KEY=VALUE",
                   help="passed to `gsdata run all` (e.g. cheaper tracking for a quick check); repeatable")
    args = p.parse_args(argv)
    report = demo(args.out, args.cameras, args.sentences, args.seed, args.faults, args.fresh, tuple(args.sets),
                  args.subject)
    ran = [c["name"] for c in report["commands"] if c["status"] == "ok"]
    failed = [c["name"] for c in report["commands"] if c["status"] == "failed"]
    print(f"gsdata demo: ran {', '.join(ran) or 'nothing'}; missing {', '.join(report['missing']) or 'nothing'}"
          f"{'; FAILED ' + ', '.join(failed) if failed else ''}; report: {args.out / 'report.md'}", file=sys.stderr)
    if report["html"]:
        print(f"gsdata demo: the HTML report: {report['html']}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
