"""Run the evaluators of `gsdata eval` and print their metrics.

The JSON printed is ``{stage: {"metrics": {name: number or bool}}}``; each stage evaluated also gets its eval
report (reports/eval/<stage>.json: metrics, details, tables), and its tables are printed (on stderr with
--json, so stdout stays one JSON document).
"""

from __future__ import annotations

import importlib
import inspect
import json
import math
from pathlib import Path

from gsdata import console
from gsdata.dataset import open_root
from gsdata.errors import GsdataError
from gsdata.step import ItemFilter
from synth.eval import EVALUATORS
from synth.eval.ablation import AblateOptions
from synth.eval.config import EvalConfig
from synth.eval.report import Table, as_evaluation, write_report


def run_eval(root: Path | None, gt: Path, stage: str, flt: ItemFilter, as_json: bool,
             ablate: AblateOptions | None = None, config: EvalConfig | None = None) -> int:
    """Evaluate ``stage`` (or all); ``ablate``: also retrain and judge the ablations of stages that have them;
    ``config``: passed to the evaluators that take one."""
    layout = open_root(root)
    gt = Path(gt)
    if not gt.is_dir():
        raise GsdataError(f"--gt {gt}: no such ground-truth folder (gsdata synth-rig writes OUT/ground_truth)")
    if stage != "all" and stage not in EVALUATORS:
        raise GsdataError(f"unknown eval stage {stage!r}; known: all, {', '.join(EVALUATORS)}")
    wanted = list(EVALUATORS) if stage == "all" else [stage]
    results: dict[str, dict[str, dict[str, float | bool]]] = {}
    unable: list[str] = []
    tables: list[Table] = []
    for name in wanted:
        evaluate = importlib.import_module(EVALUATORS[name]).evaluate
        takes = inspect.signature(evaluate).parameters
        extra = {"ablate": ablate} if ablate is not None and "ablate" in takes else {}
        if "config" in takes:
            extra["config"] = config or EvalConfig()
        try:
            evaluation = as_evaluation(evaluate(layout, gt, flt, **extra))
        except (OSError, ValueError, KeyError, GsdataError) as exc:
            # A stage that has not run on this root, or truth that lacks what it needs.
            unable.append(f"{name} ({type(exc).__name__}: {exc})")
            continue
        metrics = {k: _number(v) for k, v in evaluation.metrics.items()}
        results[name] = {"metrics": metrics}
        if metrics:
            write_report(layout, name, evaluation, metrics)
        tables += evaluation.tables
    for line in unable:
        console.say(f"could not evaluate {line}")
    for table in tables:
        if as_json:
            console.say(table.text())
        else:
            print(table.text() + "\n")
    if as_json:
        print(json.dumps(results, indent=2, sort_keys=False))
    else:
        for name, body in results.items():
            for k, v in body["metrics"].items():
                print(f"{name}.{k} = {v}")
    console.summary(f"gsdata eval: {len(results)} stage(s) evaluated, {len(unable)} could not be")
    return 1 if stage != "all" and unable else 0


def _number(v: float | bool | int | None) -> float | bool | int | None:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
