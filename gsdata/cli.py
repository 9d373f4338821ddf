"""The `gsdata` command line, generated from the stage registry and the typed configs."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sqlite3
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gsdata import __version__, console
from gsdata.config import add_arguments, cli_overrides, load_file, resolve
from gsdata.errors import ConfigError, GsdataError
from gsdata.executors import ExecutorConfig
from gsdata.registry import STAGES, Stage, StepGraph, load_stage, step_graph
from gsdata.step import ItemFilter, Step

EPILOG = """\
The canonical flow:
  gsdata synth-rig OUT --cameras 4 --sentences 3 --seed 0
  gsdata ingest OUT/recording --root OUT/data
  GSDATA_FLAME_DIR=OUT/flame gsdata run all --root OUT/data    # OUT/flame: the rig's FLAME-format head
  gsdata eval --root OUT/data --gt OUT/ground_truth --stage all --json
"""


def _csv(values: list[str] | None) -> tuple[str, ...]:
    out: list[str] = []
    for v in values or []:
        out += [x for x in v.split(",") if x]
    return tuple(out)


def _common(root_required: bool = True) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("common options")
    g.add_argument("--root", type=Path, default=os.environ.get("GSDATA_ROOT"),
                   help="dataset root (default: $GSDATA_ROOT)")
    g.add_argument("--config", type=Path, action="append", default=[],
                   help="TOML or YAML file with one section per step, plus [executor]; repeatable, "
                        "later files win (the root's gsdata.toml is read first)")
    g.add_argument("--subject", action="append", help="only these subjects (repeat or comma-separate)")
    g.add_argument("--sequence", action="append", help="only these sequences")
    g.add_argument("--camera", action="append", help="only these camera serials")
    g.add_argument("--jobs", "-j", type=int, default=os.cpu_count() or 1,
                   help="items run in parallel (default: the number of cores)")
    g.add_argument("--executor", choices=["local", "slurm", "submitit-local"], default="local",
                   help="local process pool, Slurm via submitit (job arrays, logs under the root), "
                        "or submitit's local executor")
    g.add_argument("--dry-run", action="store_true", help="print what would run and why; change nothing")
    g.add_argument("--force", action="store_true", help="run the selected items even when fresh")
    g.add_argument("--keep-going", action="store_true",
                   help="after a failure, go on with the items that do not depend on it")
    _verbosity(g)
    return p


def _verbosity(g: Any) -> None:
    g.add_argument("-v", "--verbose", action="count", default=0, help="more detail (debug log)")
    g.add_argument("-q", "--quiet", action="store_true", help="only warnings, errors and the summary")


SET_EXAMPLE = "track.sequence.frame_steps=20"
"""The --set example `gsdata run --help` prints (a test runs it: it must name a real field)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gsdata", description="From a multi-camera audio-visual head-capture rig to a released dataset "
        "and trained audio-driven Gaussian avatars.", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"gsdata {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = _common()

    wanted = sys.argv[1] if len(sys.argv) > 1 else None
    for e in STAGES:
        if wanted not in (e.name, None, "-h", "--help"):
            # Import only the stage being invoked (others pull in heavy libraries).
            p = sub.add_parser(e.name, help=e.help)
            p.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            continue
        stage = load_stage(e.name)
        p = sub.add_parser(e.name, help=e.help, description=stage.description,
                           parents=[common] if stage.common_options else [])
        if not stage.common_options:
            _verbosity(p)
        if stage.add_arguments is not None:
            stage.add_arguments(p)
        add_arguments(p, stage.config)
        p.set_defaults(handler=_stage_command, stage_name=e.name)

    p = sub.add_parser("run", help="run a target's stale or missing items, in dependency order, in parallel",
                       parents=[common])
    p.add_argument("target", nargs="?", default="all", help="'all', a stage or a step name (default: all)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="STEP.KEY=VALUE",
                   help=f"override one param of one step (or, named by its stage, of every step of the stage "
                   f"that has it), e.g. --set {SET_EXAMPLE}")
    p.add_argument("--json", action="store_true", help="with --dry-run, print the plan as JSON")
    p.set_defaults(handler=_run)

    p = sub.add_parser("status", help="fresh / stale / missing / failed counts per step and subject",
                       parents=[common])
    p.add_argument("target", nargs="?", default="all", help="'all', a stage or a step name")
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    p.add_argument("--failed", action="store_true", help="list every failed item with its error")
    p.set_defaults(handler=_status)

    p = sub.add_parser("validate", help="check every metadata file of a root against its schema")
    p.add_argument("root", type=Path, nargs="?", default=os.environ.get("GSDATA_ROOT"), help="dataset root")
    p.add_argument("--json", action="store_true", help="print violations as JSON")
    _verbosity(p)
    p.set_defaults(handler=_validate)

    p = sub.add_parser("clean", help="remove leftovers of killed runs, or the outputs of given steps",
                       parents=[common])
    p.add_argument("steps", nargs="*", help="steps whose outputs (and records) to remove; none: only leftovers")
    p.set_defaults(handler=_clean)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    if argv is not None:
        sys.argv = ["gsdata", *argv]
    parser = build_parser()
    args, unknown = parser.parse_known_args(sys.argv[1:])
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    console.setup(-1 if getattr(args, "quiet", False) else getattr(args, "verbose", 0))
    try:
        return int(args.handler(args) or 0)
    except GsdataError as exc:
        console.fatal(str(exc))
        return exc.exit_code
    except sqlite3.Error as exc:  # one the state's connection did not name (read while iterating)
        console.fatal(f"the root's cache state (.gsdata/state.sqlite) failed: {exc}; if it is damaged, move it away")
        return 1
    except KeyboardInterrupt:
        console.fatal("interrupted")
        return 130


# -- shared plumbing ----------------------------------------------------------------------------
def config_sources(args: argparse.Namespace, root: Path | None) -> list[tuple[str, dict[str, Any]]]:
    sources = []
    if root is not None and (Path(root) / "gsdata.toml").exists():
        path = Path(root) / "gsdata.toml"
        sources.append((str(path), load_file(path)))
    for path in getattr(args, "config", []):
        sources.append((str(path), load_file(path)))
    return sources


def item_filter(args: argparse.Namespace) -> ItemFilter:
    return ItemFilter(_csv(args.subject), _csv(args.sequence), _csv(args.camera))


def _plugins(sources: list[tuple[str, dict[str, Any]]]) -> tuple[str, ...]:
    mods: list[str] = []
    for source, data in sources:
        table = data.get("plugins", {})
        value = table.get("modules", []) if isinstance(table, dict) else None
        if not isinstance(value, list) or not all(isinstance(m, str) for m in value):
            raise ConfigError(f"{source} [plugins]: modules must be a list of module names")
        mods += value
    return tuple(mods)


def _sets(sets: list[str]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for s in sets:
        key, eq, value = s.partition("=")
        step, dot, field = key.partition(".")
        if not eq or not dot or not field:
            raise ConfigError(f"--set {s!r}: expected STEP.KEY=VALUE")
        out.setdefault(step, {})[field] = value
    return out


def _step_sets(graph: StepGraph, step: Step, cli: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The --set changes for ``step``: those naming it, after those naming its stage (as a config
    file's [stage] section reaches every step of the stage) whose field its config has."""
    owner = graph.owner[step.name]
    fields = {f.name for f in dataclasses.fields(step.config)} if dataclasses.is_dataclass(step.config) else set()
    staged = {k: v for k, v in cli.get(owner, {}).items() if k.split(".")[0] in fields} if owner != step.name else {}
    return {**staged, **cli.get(step.name, {})}


def run_options(args: argparse.Namespace, graph: StepGraph, steps: list[Step],
                 sources: list[tuple[str, dict[str, Any]]], cli: dict[str, dict[str, Any]], target: str,
                 plugins: tuple[str, ...]):
    from gsdata.scheduler import RunOptions

    stages = set(graph.owner.values())
    for name in cli:
        if name not in graph.steps and name not in stages:
            raise ConfigError(f"--set: unknown step {name!r}; known: {', '.join(sorted(graph.steps))}")
        if name not in graph.steps:
            known = {f.name for s in graph.steps.values() if graph.owner[s.name] == name
                     for f in dataclasses.fields(s.config)}
            unknown = sorted(k for k in cli[name] if k.split(".")[0] not in known)
            if unknown:
                raise ConfigError(f"--set: no step of stage {name!r} has {', '.join(unknown)}")
    params = {s.name: resolve(s.config, sources, [graph.owner[s.name], s.name], _step_sets(graph, s, cli))
              for s in steps}
    executor_config = resolve(ExecutorConfig, sources, "executor", {})
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    return RunOptions(target=target, filter=item_filter(args), jobs=args.jobs, executor=args.executor,
                      executor_config=executor_config, force=args.force, keep_going=args.keep_going,
                      params=params, plugins=plugins, command=tuple(["gsdata", *sys.argv[1:]]))


def execute(args: argparse.Namespace, target: str, steps: list[Step], opts: Any, as_json: bool = False,
            prepare: Any = None) -> int:
    """Run (or with --dry-run, plan) `steps` over the root; the exit code of the command."""
    from gsdata.dataset import open_root
    from gsdata.scheduler import dump_plan, plan_all, run_target

    layout = open_root(args.root)
    if args.dry_run:
        plans = plan_all(layout, steps, opts)
        if as_json:
            import json

            print(json.dumps(dump_plan(plans), indent=2))
            return 0
        n_run = 0
        for plan in plans:
            for p in plan.items:
                if p.verdict != "fresh":
                    n_run += 1
                    print(f"{plan.step.name} {p.label}: {'would run' if p.verdict == 'run' else 'blocked'}: "
                          f"{'; '.join(p.reasons)}")
        fresh = sum(1 for plan in plans for p in plan.items if p.verdict == "fresh")
        console.summary(f"gsdata run {target} --dry-run: {n_run} would run, {fresh} fresh")
        return 0
    summary = run_target(layout, steps, opts, prepare)
    console.summary(summary.line(target))
    for step, label, error in summary.failures[:20]:
        console.say(f"  failed: {step} {label}: {error.strip().splitlines()[0]}")
    return 0 if summary.ok else 1


# -- commands -------------------------------------------------------------------------------------
def _stage_command(args: argparse.Namespace) -> int:
    stage: Stage = load_stage(args.stage_name)
    sources = config_sources(args, getattr(args, "root", None))
    section = args.stage_name
    config = resolve(stage.config, sources, section, cli_overrides(args))
    if stage.command is not None:
        return int(stage.command(args, config) or 0)
    return run_stage_steps(args, config)


def run_stage_steps(args: argparse.Namespace, config: Any = None) -> int:
    """Run the steps of the invoked stage over the root (also for a stage command that, for some
    arguments, is a plain DAG run: `gsdata train` without --from-export)."""
    stage: Stage = load_stage(args.stage_name)
    if config is None:
        config = resolve(stage.config, config_sources(args, getattr(args, "root", None)), args.stage_name,
                         cli_overrides(args))
    prepare = stage.prepare(args, config) if stage.prepare is not None else None
    sources = config_sources(args, args.root)
    plugins = _plugins(sources)
    graph = step_graph(plugins)
    steps = graph.order([s.name for s in stage.steps])
    cli = {s.name: cli_overrides(args) for s in stage.steps}
    opts = run_options(args, graph, steps, sources, cli, args.stage_name, plugins)
    return execute(args, args.stage_name, steps, opts, prepare=prepare)


def _run(args: argparse.Namespace) -> int:
    from gsdata.dataset import open_root

    open_root(args.root)
    sources = config_sources(args, args.root)
    plugins = _plugins(sources)
    graph = step_graph(plugins)
    steps = graph.resolve(args.target)
    if not steps:
        console.summary(f"gsdata run {args.target}: no steps are built yet; nothing to run")
        return 0
    opts = run_options(args, graph, steps, sources, _sets(args.sets), args.target, plugins)
    return execute(args, args.target, steps, opts, as_json=args.json)


def _status(args: argparse.Namespace) -> int:
    from gsdata.dataset import open_root
    from gsdata.status import print_status, status_table

    layout = open_root(args.root)
    sources = config_sources(args, args.root)
    plugins = _plugins(sources)
    graph = step_graph(plugins)
    steps = graph.resolve(args.target) if graph.steps else []
    opts = run_options(args, graph, steps, sources, {}, args.target, plugins)
    table = status_table(layout, steps, opts)
    print_status(table, layout, as_json=args.json, show_failed=args.failed)
    return 0


def _validate(args: argparse.Namespace) -> int:
    from gsdata.validate import print_violations, validate_root

    if args.root is None:
        raise GsdataError("gsdata validate: give a ROOT (or set GSDATA_ROOT)")
    found, checked = validate_root(Path(args.root))
    print_violations(found, checked, as_json=args.json)
    return 1 if found else 0


def _clean(args: argparse.Namespace) -> int:
    from gsdata.clean import clean

    sources = config_sources(args, args.root)
    plugins = _plugins(sources)
    graph = step_graph(plugins)
    for name in args.steps:
        if name not in graph.steps:
            raise GsdataError(f"gsdata clean: unknown step {name!r}; known: {', '.join(sorted(graph.steps))}")
    steps = [graph.steps[n] for n in args.steps]
    opts = run_options(args, graph, steps, sources, {}, "clean", plugins)
    return clean(args.root, steps, opts, dry_run=args.dry_run)


if __name__ == "__main__":
    sys.exit(main())
