"""``benchmarks/default_filter.py``: the verdicts of its report (a paired loss is flagged, a tie
is not, 'best' is the better of the kinematic filter and the GRU alone at each delay) and the
runner's paired difference it rests on."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from torchrl_delay.experiments.runner import paired_difference, paired_verdict

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "default_filter.py"


def _benchmark():
    spec = importlib.util.spec_from_file_location("default_filter_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _seeds(*values):
    return dict(enumerate(values))


def test_report_flags_a_paired_loss_and_names_the_better_baseline():
    bench = _benchmark()
    table = {
        ("undelayed", "none"): _seeds(10.0, 11.0, 12.0, 13.0),
        # d = 2: the GRU alone is best and GRU-K equals it on every seed
        ("stale", "fixed:2"): _seeds(5.0, 6.0, 7.0, 8.0),
        ("kinematic", "fixed:2"): _seeds(6.0, 7.0, 8.0, 9.0),
        ("gru_alone", "fixed:2"): _seeds(9.0, 10.0, 11.0, 12.0),
        ("gru_kalman", "fixed:2"): _seeds(9.0, 10.0, 11.0, 12.0),
        # d = 6: the kinematic filter is best and GRU-K trails it by 1 on every seed (+- 0.1)
        ("stale", "fixed:6"): _seeds(1.0, 2.0, 3.0, 4.0),
        ("kinematic", "fixed:6"): _seeds(8.0, 9.0, 10.0, 11.0),
        ("gru_alone", "fixed:6"): _seeds(6.0, 7.0, 8.0, 9.0),
        ("gru_kalman", "fixed:6"): _seeds(7.0, 8.1, 8.9, 10.0),
    }
    facts = {
        "label": "toy",
        "path": "toy.yaml",
        "episodes": 3,
        "max_steps": 5,
        "settings": ["fixed:2", "fixed:6"],
        "seconds": 0.0,
        "choice": {
            "agents": {
                "choice_by_horizon": {"2": {"a": "world_model"}, "6": {"a": "kinematic"}},
                "open_loop_error_by_step": {"a": {}},
            }
        },
    }
    lines, findings = bench.report(table, facts)
    assert findings[0].endswith("GRU-K − gru_alone +0.000 ± 0.000 (tie)")
    assert "(worse)" not in findings[0]
    assert "GRU-K − kinematic -1.000" in findings[1] and findings[1].endswith("(worse)")
    assert "GRU-K − GRU alone +1.000" in findings[1] and "(better);" in findings[1]
    assert "* a: world_model / kinematic" in lines
    # below 1 % of the undelayed return (11.5) a clear difference is a tie
    table[("gru_kalman", "fixed:2")] = _seeds(8.99, 9.99, 10.99, 11.99)
    _, findings = bench.report(table, facts)
    assert findings[0].endswith("(tie)") and "GRU-K − GRU alone -0.010 ± 0.000 (tie)" in findings[0]
    row = next(line for line in lines if line.startswith("| fixed:6 |"))
    # rho of GRU-K at d = 6: (8.5 - 2.5) / (11.5 - 2.5), then its paired gain over the GRU alone
    assert f"| {(8.5 - 2.5) / 9.0:.2f} | +1.000 ± " in row


def test_paired_difference_is_the_mean_and_two_standard_errors_of_per_seed_gaps():
    mean, err = paired_difference(_seeds(3.0, 5.0, 4.0), _seeds(1.0, 2.0, 3.0))
    assert mean == pytest.approx(2.0)
    assert err == pytest.approx(2 * 1.0 / math.sqrt(3))
    assert math.isnan(paired_difference({0: 1.0}, {0: 0.5})[1])
    assert paired_verdict(-2.0, 1.0) == "worse" and paired_verdict(0.5, 1.0) == "tie"
    # a systematic difference of a millionth is many standard errors wide and still a tie
    assert paired_verdict(-1e-5, 1e-6) == "worse" and paired_verdict(-1e-5, 1e-6, 0.1) == "tie"
    with pytest.raises(ValueError, match="same seeds"):
        paired_difference({0: 1.0, 1: 2.0}, {0: 1.0})
