"""reports/eval/<stage>.json: what `gsdata eval` writes is a schema'd file that `gsdata validate` accepts."""

from __future__ import annotations

import json
import math

from gsdata.dataset import init_root
from gsdata.validate import validate_root
from synth.eval.report import Evaluation, Table, write_report


def test_an_eval_report_validates_with_nan_as_null_and_its_tables(tmp_path):
    layout = init_root(tmp_path / "root")
    table = Table("ablation", ("row", "psnr"), (("full", 31.5), ("w/o colour MLP", math.nan)))
    evaluation = Evaluation(metrics={"psnr_val": 31.5}, details={"lpips": {"net": "vgg"}}, tables=(table,))
    path = write_report(layout, "avatar", evaluation, {"psnr_val": 31.5, "lpips_val": math.nan})
    doc = json.loads(path.read_text())
    assert doc["schema"] == "gsdata/eval-report@1" and doc["metrics"]["lpips_val"] is None
    assert doc["tables"][0]["rows"][1] == ["w/o colour MLP", None] and "| full" in doc["tables"][0]["text"]
    violations, checked = validate_root(layout.root)
    assert checked >= 2 and violations == [], violations


def test_validate_names_an_eval_report_without_its_schema(tmp_path):
    layout = init_root(tmp_path / "root")
    path = layout.eval_report("ingest")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"stage": "ingest", "metrics": {}}))
    violations, _ = validate_root(layout.root)
    assert [v[0] for v in violations] == ["reports/eval/ingest.json"], violations
