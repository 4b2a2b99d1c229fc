"""benchmarks/tag_prey_predictability.py: the prey's motion rebuilt from a predator's joint stream."""

import sys
from pathlib import Path

import pytest

from torchrl_delay.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs/world_model/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.yaml"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import tag_prey_predictability
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return tag_prey_predictability


def test_the_prey_policy_and_the_integrator_predict_every_free_step_exactly(bench):
    """Away from contacts the prey's next velocity is its greedy action on the observation rebuilt
    from the stream, through the scenario's integrator: exact on every free step, while the
    damping-only guess is not; the contact steps carry all of the remaining error, and with the
    contact forces every step is exact, also as the first open-loop step."""
    from torchrl_delay.cli.train_world_model import WorldModelJobConfig

    cfg = load_config(WorldModelJobConfig, CONFIG, ["data.num_envs=20"])
    model_name = CONFIG.stem + ".pt"
    rows, meta = bench.measure(
        cfg,
        [str(ROOT / "artifacts/world_models" / model_name)],
        frames=1000,
        seed=3,
        horizons=(1, 3),
    )
    exact = rows[bench.POLICY]
    assert meta["transitions"] > 2000 and 0 < meta["contact_fraction"] < 1
    assert exact["exact_free"] == 1.0 and exact["free"] < 1e-8
    assert exact["contact_share"] > 0.999
    # with the contact forces the prey's physics is the scenario's on every step
    assert rows[bench.POLICY_CONTACTS]["all"] < 1e-8
    open_loop = meta["open_loop"]
    assert open_loop[f"{model_name} + {bench.POLICY_CONTACTS}"][1]["prey_vel"] < 1e-5
    assert open_loop[model_name][1]["prey_vel"] > 0.05
    assert open_loop[model_name][3]["other predators"] > open_loop[model_name][1]["other predators"]
    assert rows["damping only"]["exact_free"] < 0.5 and rows["damping only"]["free"] > 0.1
    model = rows[model_name]
    assert 0 < model["all"] < rows["damping only"]["all"]


def test_a_per_block_config_is_refused(bench):
    from torchrl_delay.cli.train_world_model import WorldModelJobConfig

    cfg = load_config(WorldModelJobConfig, CONFIG, ["train.joint=false"])
    with pytest.raises(ValueError, match="joint world-model config"):
        bench.measure(cfg, frames=100)
