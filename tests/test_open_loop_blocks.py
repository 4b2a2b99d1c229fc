"""``benchmarks/open_loop_blocks.py`` on a task whose data-collecting policy is recurrent."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import open_loop_blocks  # noqa: E402

CONFIG = ROOT / "configs/world_model/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.yaml"
MODEL = ROOT / "artifacts/world_models/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.pt"


def test_a_recurrent_collecting_policy_gets_its_inputs(tmp_path):
    # the recurrent QMIX predators read a hidden state and is_init: without their input transforms
    # the collection fails; with them every block has a finite error and the exact obstacles none
    out = tmp_path / "table.md"
    args = ["--config", str(CONFIG), "--models", str(MODEL), "--frames", "300", "--horizon", "3"]
    text = open_loop_blocks.main([*args, "--out", str(out)])
    row = next(line for line in text.splitlines() if line.startswith(f"| {MODEL.name}"))
    values = [float(v) for v in row.strip("|").split("|")[2:]]
    assert len(values) == 7  # six blocks and their RMS
    assert values[0] == values[1] == 0.0  # the obstacles do not move
    assert all(0.0 < v < 1.0 for v in values[2:])
    assert out.read_text().strip() == text.strip()
