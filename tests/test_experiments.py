"""Experiment settings and the runner (on the shipped VMAS balance policy, tiny sizes)."""

from __future__ import annotations

import csv
import math
import os

import pytest

from torchrl_delay.channel import GilbertElliottLoss, RDCUniformDelay, UniformDelay
from torchrl_delay.experiments.runner import recovery, run_experiment
from torchrl_delay.experiments.settings import parse_setting

POLICY = "results/policies/mappo_vmas_balance.pt"


def test_parse_settings():
    s = parse_setting("uniform:3:9+ge:0.3:4+noise:0.1")
    delay, loss = s.channel_models()
    assert isinstance(delay, UniformDelay) and isinstance(loss, GilbertElliottLoss)
    assert loss.loss_rate() == pytest.approx(0.3) and s.noise == 0.1 and s.max_delay == 9
    assert isinstance(parse_setting("rdc:6:12").channel_models()[0], RDCUniformDelay)
    assert parse_setting("fixed:6").fixed_delay == 6 and parse_setting("none").fixed_delay == 0
    assert parse_setting("fixed:6+bernoulli:0.1").fixed_delay is None
    assert parse_setting("poisson:4").max_delay >= 12
    for bad, match in [
        ("fixed", "takes 1"),
        ("fixed:2+uniform:1:3", "two delay"),
        ("lag:3", "unknown part"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_setting(bad)


def test_recovery_ratio():
    assert recovery(8.0, 4.0, 12.0) == 0.5
    assert math.isnan(recovery(1.0, 3.0, 3.0))
    assert math.isnan(recovery(0.86, 0.85, 0.86, noise=0.03)), (
        "a gap within the noise gives no ratio"
    )


@pytest.mark.skipif(not os.path.exists(POLICY), reason="needs the shipped balance policy")
def test_runner_is_reproducible_and_writes_its_outputs(tmp_path):
    config = {
        "task": "vmas/balance",
        "policy": POLICY,
        "methods": ["undelayed", "stale", "kinematic"],
        "settings": ["fixed:0", "uniform:2:6+ge:0.2:3"],
        "seeds": [0, 1],
        "episodes": 4,
        "max_steps": 12,
        "progress": False,
    }
    rows = run_experiment({**config, "out_dir": str(tmp_path / "a")})
    again = run_experiment({**config, "out_dir": str(tmp_path / "b")})
    assert len(rows) == 2 * (1 + 2 * 2)
    assert [r["mean_return"] for r in rows] == [r["mean_return"] for r in again], (
        "same seeds, same numbers"
    )
    by = {(r["method"], r["setting"], r["seed"]): r["mean_return"] for r in rows}
    for seed in (0, 1):
        assert by[("stale", "fixed:0", seed)] == by[("undelayed", "none", seed)], (
            "no delay = undelayed"
        )
    assert by[("stale", "uniform:2:6+ge:0.2:3", 0)] != by[("undelayed", "none", 0)]
    for name in ("results.csv", "settings.json", "table.md", "return_by_setting.png"):
        assert (tmp_path / "a" / name).exists()
    with open(tmp_path / "a" / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    assert "ρ kinematic" in (tmp_path / "a" / "table.md").read_text()
