"""`gsdata eval`: each stage's outputs judged against the synthetic rig's ground truth.

With the synthetic rig, these are the only modules that read ground truth; no pipeline module
imports them. Each evaluator module exposes ``evaluate(layout, gt, item_filter) -> metrics``.
"""

from __future__ import annotations

EVALUATORS: dict[str, str] = {
    "ingest": "synth.eval.ingest",
    "calibration": "synth.eval.calibration",
    "align": "synth.eval.align",
    "matte": "synth.eval.matting",
    "landmarks": "synth.eval.landmarks",
    "track": "synth.eval.track",
    "avatar": "synth.eval.avatar",
    "speech": "synth.eval.speech",
}
"""`gsdata eval --stage` name -> the module judging that stage, in pipeline order."""
