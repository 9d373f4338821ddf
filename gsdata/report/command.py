"""The `gsdata report` command (not a DAG step: it reads what the steps wrote)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata import console
from gsdata.registry import Stage
from gsdata.report.config import ReportConfig


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", type=Path, nargs="?", metavar="ROOT", help="dataset root (or --root / $GSDATA_ROOT)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="the index page to write (default: ROOT/reports/index.html); its pictures and the "
                             "subject and sequence pages go in a folder beside it, INDEX_files/")


def _status(args: argparse.Namespace):
    from gsdata.cli import _plugins, config_sources, run_options
    from gsdata.registry import step_graph
    from gsdata.status import status_table

    sources = config_sources(args, args.root)
    plugins = _plugins(sources)
    graph = step_graph(plugins)
    if not graph.steps:
        return None
    steps = graph.resolve("all")
    return status_table(args.layout, steps, run_options(args, graph, steps, sources, {}, "all", plugins))


def _command(args: argparse.Namespace, config: ReportConfig) -> int:
    from gsdata.dataset import open_root
    from gsdata.report.build import build_report

    args.root = args.dataset or args.root
    args.layout = open_root(args.root)
    out = args.output or args.layout.reports_dir / "index.html"
    summary = build_report(args.layout, config, out, _status(args))
    for problem in summary.problems:
        console.say(f"gsdata report: not drawn: {problem}")
    console.summary(f"gsdata report: {len(summary.pages)} pages -> {summary.index}")
    print(summary.index)
    return 0


STAGE = Stage(description="Write a static HTML report of a root (DAG status, stage metrics, pictures, "
              "per subject and sequence pages) from what the stages wrote.",
              config=ReportConfig, add_arguments=_arguments, command=_command)
