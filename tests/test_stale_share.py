"""``benchmarks/stale_share.py``: the per-seed share of the delay-free return kept on the stale
view, RDC's oracle share beside it, the ±15 % verdict, and the shipped document is what the
script writes from the shipped runs."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "stale_share.py"


def _benchmark():
    spec = importlib.util.spec_from_file_location("stale_share_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _run(tmp_path: Path, rows: list[tuple[str, str, int, float]]) -> Path:
    out = tmp_path / "run"
    out.mkdir()
    settings = {"task": "mpe/simple_tag_v3", "run": "toy", "layout": None}
    (out / "settings.json").write_text(json.dumps(settings))
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "method", "setting", "seed", "mean_return", "std_return", "episodes"])
        for method, setting, seed, ret in rows:
            w.writerow(["toy", method, setting, seed, ret, 1.0, 10])
    config = tmp_path / "stale_share_toy.yaml"
    config.write_text(yaml.safe_dump({"out_dir": str(out)}))
    return config


def test_share_is_per_seed_and_compared_with_rdcs_oracle(tmp_path):
    bench = _benchmark()
    # seed 0 keeps 40 % at d = 6 and 10 % at d = 12, seed 1 keeps 44 % and 10 %
    config = _run(
        tmp_path,
        [
            ("undelayed", "none", 0, 100.0),
            ("undelayed", "none", 1, 50.0),
            ("stale", "fixed:6", 0, 40.0),
            ("stale", "fixed:6", 1, 22.0),
            ("stale", "fixed:12", 0, 10.0),
            ("stale", "fixed:12", 1, 5.0),
        ],
    )
    name, cells, within = bench.share_row(bench.run_folder(config))
    assert name == "`toy`"
    assert cells[0] == "75.00 (225.0)" and cells[1] == "213.4"  # RDC's scale: 3x
    assert cells[3] == "0.420 ± 0.020"  # per seed (0.40, 0.44), not 62 / 150 = 0.413
    assert cells[4] == f"{84.5 / 213.4:.3f}"
    assert cells[5] == f"{100 * (0.42 / (84.5 / 213.4) - 1):+.1f} %"
    assert within == [True, False]  # 0.42 vs 0.396 is inside the band, 0.10 vs 0.310 is not
    text = bench.document([config])
    assert "within ± 15 % of RDC's share at d = 6; outside at d = 12" in text


def test_a_run_without_its_stale_rows_is_refused(tmp_path):
    bench = _benchmark()
    config = _run(tmp_path, [("undelayed", "none", 0, 1.0), ("stale", "fixed:6", 0, 0.5)])
    with pytest.raises(SystemExit, match=r"no rows for \['fixed:12'\]"):
        bench.share_row(bench.run_folder(config))


def test_the_shipped_document_is_what_the_script_writes(monkeypatch):
    bench = _benchmark()
    monkeypatch.chdir(ROOT)
    shipped = (ROOT / "results" / "policies" / "stale_share.md").read_text()
    configs = [
        Path(line.split("--config ")[1]) for line in shipped.splitlines() if "--config " in line
    ]
    assert configs, "the document lists its experiment configs"
    assert bench.document(configs) == shipped
