"""Mistakes a user makes, each refused with an error naming the problem and the fix (or, where the
input is valid, a correct result): corrupt weights, truthy non-bools, stacked command channels,
unseeded transforms under ``set_seed``, action keys, parameter shapes, seeds, model settings and
config sources."""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import pytest
import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_delay.channel import (
    ActionDelay,
    DelayChannel,
    FixedDelay,
    HoldDelay,
    NoLoss,
    UniformDelay,
)
from torchrl_delay.config import ConfigError, load_config
from torchrl_delay.envs import make_env
from torchrl_delay.experiments import ExperimentConfig
from torchrl_delay.experiments.settings import parse_method, parse_setting
from torchrl_delay.filtering import BeliefFilter, ZeroOrderHold
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts import (
    Block,
    GroupLayout,
    LayoutError,
    ObservationLayout,
    Segment,
    get_layout,
)
from torchrl_delay.policies import PolicyCheckpointError, build_actor, load_policy, save_policy
from torchrl_delay.seeding import SeededTransformedEnv
from torchrl_delay.world_model import (
    GRUWorldModel,
    StreamDataConfig,
    WorldModelCheckpointError,
    load_world_model,
    save_world_model,
)

ROOT = Path(__file__).resolve().parents[1]
TASK = "vmas/balance"
LAYOUT = get_layout(TASK)
TINY = {"task": TASK, "env": {"max_steps": 10}, "actor": {"num_cells": [8]}}
KEY = ("agents", "action")


def tiny_env(**kwargs):
    return make_env(TASK, num_envs=2, max_steps=10, **kwargs)


# ----------------------------------------------------------------------- 1, 2, 10: policy files
@pytest.fixture
def tiny_policy(tmp_path):
    actor = build_actor(TINY, tiny_env(seed=0))
    save_policy(actor, tmp_path / "p", {"task": TASK, "algorithm": "mappo", "config": TINY})
    return tmp_path / "p.pt"


def _rewrite(pt: Path, change) -> dict:
    state = torch.load(pt, weights_only=True)
    state = {k: change(k, v) for k, v in state.items()}
    torch.save(state, pt)
    return state


def _refused(pt: Path, *patterns: str) -> str:
    with pytest.raises(PolicyCheckpointError) as err:
        load_policy(pt)
    message = str(err.value)
    for pattern in (str(pt), *patterns):
        assert pattern in message, message
    return message


def test_nan_policy_weights_are_refused_naming_the_file_and_the_tensor(tiny_policy):
    bias = next(k for k in torch.load(tiny_policy, weights_only=True) if k.endswith("bias"))

    def one_nan(k, v):
        if k == bias:
            v = v.clone()
            v[0] = float("nan")
        return v

    _rewrite(tiny_policy, one_nan)
    _refused(tiny_policy, repr(bias), "1 NaN or infinite value(s)")
    _rewrite(tiny_policy, lambda k, v: torch.full_like(v, float("nan")))
    _refused(tiny_policy, "NaN or infinite", "corrupt")


def test_integer_policy_weights_are_refused(tiny_policy):
    _rewrite(tiny_policy, lambda k, v: (v * 3).long())
    _refused(tiny_policy, "torch.int64", "expects floating weights (torch.float32)")


def test_float64_policy_weights_load_when_exact_and_are_refused_when_rounded(tiny_policy):
    env = tiny_env(seed=0)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        before = load_policy(tiny_policy, env=env)(td.clone())[KEY]
        _rewrite(tiny_policy, lambda k, v: v.double())  # exact: float32 holds every value
        after = load_policy(tiny_policy, env=env)(td.clone())[KEY]
    assert torch.equal(before, after)
    _rewrite(tiny_policy, lambda k, v: v + 1e-12)  # float64 values float32 cannot hold
    _refused(tiny_policy, "torch.float64", "cannot hold its values exactly")


def test_an_empty_policy_file_is_called_empty(tiny_policy):
    tiny_policy.write_bytes(b"")
    message = _refused(tiny_policy, "empty (0 bytes)")
    assert "text file" not in message


def _tiny_world_model(path: Path, joint: bool = False) -> GRUWorldModel:
    model = GRUWorldModel(LAYOUT["agents"].block_sizes, hidden_size=8, joint=joint)
    save_world_model(model, path, LAYOUT)
    return model


def test_world_model_weights_follow_the_same_dtype_rules(tmp_path):
    path = tmp_path / "wm.pt"
    _tiny_world_model(path)
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"]["gru.weight_hh_l0"] = ckpt["state_dict"]["gru.weight_hh_l0"].long()
    torch.save(ckpt, path)
    with pytest.raises(
        WorldModelCheckpointError, match=r"'gru.weight_hh_l0' is stored as torch.int"
    ):
        load_world_model(path)
    path.write_bytes(b"")
    with pytest.raises(WorldModelCheckpointError, match=r"empty \(0 bytes\)"):
        load_world_model(path)


# ---------------------------------------------------------------------------- 3: bool options
BOOL_OPTIONS = [
    (lambda v: GRUWorldModel([4, 4], hidden_size=8, joint=v), "joint"),
    (lambda v: StreamLayout(LAYOUT["agents"], joint=v), "joint"),
    (lambda v: DelayChannel(LAYOUT, fifo=v), "fifo"),
    (lambda v: DelayChannel(LAYOUT, emit_packets=v), "emit_packets"),
    (lambda v: ActionDelay(KEY, fifo=v), "fifo"),
]


@pytest.mark.parametrize("value", ["False", 1, None])
def test_every_bool_option_refuses_truthy_non_bools(value):
    for build, name in BOOL_OPTIONS:
        with pytest.raises(TypeError, match=rf"{name} must be True or False, got {value!r}"):
            build(value)
        assert build(False) is not None
    assert GRUWorldModel([4, 4], hidden_size=8, joint=False).joint is False
    for text in ("'False'", "0", "[]"):  # the config reader: a quoted or numeric override
        with pytest.raises(ConfigError, match="wandb: must be true or false"):
            load_config(ExperimentConfig, overrides=[f"wandb={text}"])
    with pytest.raises(ConfigError, match="progress: must be true or false"):
        load_config(ExperimentConfig, {"progress": "False"})


# ---------------------------------------------------------------------- 4, 6, 7: ActionDelay
def test_two_action_delays_on_one_action_are_refused():
    with pytest.raises(ValueError, match=r"already delayed by ActionDelay.*FixedDelay\(5\)"):
        TransformedEnv(
            tiny_env(), Compose(ActionDelay(KEY, FixedDelay(2)), ActionDelay(KEY, FixedDelay(3)))
        )
    env = TransformedEnv(tiny_env(), ActionDelay(KEY, FixedDelay(2)))
    with pytest.raises(ValueError, match="one ActionDelay per action"):
        env.append_transform(ActionDelay(KEY, FixedDelay(3)))
    nested = TransformedEnv(
        TransformedEnv(tiny_env(), ActionDelay(KEY, FixedDelay(2))), auto_unwrap=False
    )
    with pytest.raises(ValueError, match="already delayed"):
        nested.append_transform(ActionDelay(KEY, FixedDelay(3)))
    # the fix the message names: one transform with the total delay
    env = TransformedEnv(tiny_env(seed=0), ActionDelay(KEY, FixedDelay(5)))
    td = env.rollout(8)
    assert td["next", "agents", "action_age"][0, :, 0, 0].tolist() == [1, 2, 3, 4, 5, 5, 5, 5]


def test_a_missing_action_key_lists_the_env_actions():
    with pytest.raises(KeyError) as err:
        TransformedEnv(tiny_env(), ActionDelay(("agents", "act")))
    assert str(err.value) == (
        "ActionDelay: the env has no action ('agents', 'act'); its actions are "
        "[('agents', 'action')]."
    )


def test_a_nested_key_given_as_a_list_is_refused_with_the_tuple_named():
    with pytest.raises(KeyError, match=r"nested key is a tuple: pass ActionDelay\(\('agents'"):
        TransformedEnv(tiny_env(), ActionDelay(["agents", "action"]))
    with pytest.raises(TypeError, match=r"a nested key is a tuple: \('agents', 'action'\)"):
        ActionDelay([["agents", "action"]])


@pytest.mark.parametrize("delay", [[1, 5], [1, 3, 5]])
def test_one_dimensional_command_delays_are_refused_at_construction(delay):
    with pytest.raises(ValueError, match=r"command streams are \[A, 1\].*a column \[A, 1\]"):
        ActionDelay(KEY, FixedDelay(delay))


def test_command_delays_per_agent_must_match_the_agents():
    with pytest.raises(ValueError, match=r"\[A, 1\] = \[3, 1\] \(3 agents"):
        TransformedEnv(tiny_env(), ActionDelay(KEY, FixedDelay([[1], [2]])))
    env = TransformedEnv(tiny_env(seed=0), ActionDelay(KEY, FixedDelay([[1], [2], [3]])))
    assert env.rollout(4)["next", "agents", "action_age"][0, -1, :, 0].tolist() == [1, 2, 3]


@pytest.mark.parametrize(
    ("delay", "match"),
    [
        (lambda: FixedDelay([[1], [2]]), r"shape \[2, 1\].*\[A, K\] = \[3, 2\] \(3 receivers"),
        (lambda: FixedDelay([1, 3, 5]), r"shape \[3\].*one per block \[K\] = \[2\]"),
        (lambda: HoldDelay(FixedDelay([1, 2]), p=[0.1, 0.2, 0.3]), "do not broadcast together"),
        (lambda: UniformDelay([1, 2], [3, 4, 5]), r"low of shape \[2\], high of shape \[3\]"),
    ],
)
def test_channel_parameter_shapes_name_the_layout(delay, match):
    with pytest.raises(ValueError, match=match):
        DelayChannel(LAYOUT, delay())


# ------------------------------------------------------------------------------- 5: seeding
def _channel_env(cls=TransformedEnv, delay=None, seed=None):
    channel = DelayChannel(LAYOUT, delay or UniformDelay(0, 6), seed=seed)
    return cls(tiny_env(), channel)


def _unseeded_warnings(build) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = build()
        env.set_seed(0)
        env.reset()
        env.reset()
    return [str(w.message) for w in caught if "never seeded" in str(w.message)]


def test_set_seed_on_a_plain_transformed_env_warns_once_with_the_fix():
    (message,) = _unseeded_warnings(_channel_env)
    assert "SeededTransformedEnv" in message and "seed_transforms" in message and "seed=" in message
    serial = _unseeded_warnings(lambda: SerialEnv(2, _channel_env))
    assert len(serial) == 2  # one per worker
    assert _unseeded_warnings(lambda: _channel_env(seed=3)) == []
    assert _unseeded_warnings(lambda: _channel_env(delay=FixedDelay(2))) == []  # nothing random
    assert _unseeded_warnings(lambda: _channel_env(SeededTransformedEnv)) == []
    # the fix the warning names: SeededTransformedEnv.set_seed reaches the channel
    ages = []
    for seed in (0, 1):
        env = _channel_env(SeededTransformedEnv)
        env.set_seed(seed)
        ages.append(env.rollout(8)["next", "agents", "block_age"])
    assert not torch.equal(ages[0], ages[1])


def test_an_unseeded_channel_follows_the_seed_a_parallel_env_worker_gets():
    """A ParallelEnv worker answers ``set_seed(s)`` with ``torch.manual_seed(s)`` and then
    ``env.set_seed(s)`` (torchrl 0.15); done here in-process, on envs built before it."""

    def worker_run(seed):
        env = _channel_env()
        torch.manual_seed(seed)
        env.set_seed(seed)
        return env.rollout(8)["next", "agents", "block_age"]

    first, other, again = worker_run(0), worker_run(1), worker_run(0)
    assert not torch.equal(first, other)
    assert torch.equal(first, again)


# --------------------------------------------------------------------------------- 8: seeds
@pytest.mark.parametrize(
    ("cls", "data", "key"),
    [
        (ExperimentConfig, {"seeds": [0, -1]}, "seeds[1]"),
        (ExperimentConfig, {"seeds": [2**32]}, "seeds[0]"),
        (ExperimentConfig, {"calibration_seed": -5}, "calibration_seed"),
        (StreamDataConfig, {"seed": -1}, "seed"),
    ],
)
def test_seeds_outside_numpys_range_are_refused_when_the_config_is_built(cls, data, key):
    with pytest.raises(ConfigError, match=re.escape(key) + ": must be an integer seed"):
        load_config(cls, data)


def test_experiment_seeds_are_checked_when_built_directly():
    with pytest.raises(
        ValueError, match=r"seeds\[0\] must be an integer seed in \[0, 2\*\*32 - 1\]"
    ):
        ExperimentConfig(seeds=[-1])
    assert load_config(ExperimentConfig, {"seeds": [0, 2**32 - 1]}).seeds == [0, 2**32 - 1]


# ------------------------------------------------------------------- 9: world-model settings
def test_a_joint_state_dict_into_a_per_block_model_names_the_setting():
    joint = GRUWorldModel([6, 6], hidden_size=8, joint=True)
    with pytest.raises(RuntimeError, match=r"joint model.*per-block.*build it with joint=True"):
        GRUWorldModel([6, 6], hidden_size=8).load_state_dict(joint.state_dict())
    with pytest.raises(RuntimeError, match=r"per-block model.*build it with joint=False"):
        joint.load_state_dict(GRUWorldModel([6, 6], hidden_size=8).state_dict())
    with pytest.raises(RuntimeError, match="hidden_size: state dict 8, model 16"):
        GRUWorldModel([6, 6], hidden_size=16).load_state_dict(
            GRUWorldModel([6, 6], hidden_size=8).state_dict()
        )


def test_a_checkpoint_whose_config_lost_joint_names_the_setting(tmp_path):
    path = tmp_path / "wm.pt"
    _tiny_world_model(path, joint=True)
    ckpt = torch.load(path, weights_only=True)
    del ckpt["config"]["joint"]  # read as a per-block model
    torch.save(ckpt, path)
    with pytest.raises(WorldModelCheckpointError, match=r"joint model.*joint=True"):
        load_world_model(path, LAYOUT)


# ----------------------------------------------------------------------- 10: config sources
def test_a_bad_override_is_named_not_the_file():
    with pytest.raises(ConfigError) as err:
        load_config(ExperimentConfig, ROOT / "configs" / "quickstart.yaml", ["episodes=-3"])
    assert str(err.value).startswith("override 'episodes=-3'"), err.value
    assert "episodes must be >= 1, got -3" in str(err.value)
    with pytest.raises(ConfigError, match=r"^override 'seeds=\[-1\]'"):
        load_config(ExperimentConfig, ROOT / "configs" / "quickstart.yaml", ["seeds=[-1]"])


def test_the_experiment_command_names_the_override(capsys):
    from torchrl_delay.cli.run_experiment import main

    with pytest.raises(SystemExit) as err:
        main(["--config", str(ROOT / "configs" / "quickstart.yaml"), "episodes=-3"])
    assert err.value.code == 2
    assert "override 'episodes=-3'" in capsys.readouterr().err


def test_a_config_of_another_command_names_that_command():
    path = ROOT / "configs" / "mappo_vmas_balance.yaml"
    with pytest.raises(ConfigError) as err:
        load_config(ExperimentConfig, path)
    message = str(err.value)
    assert "looks like a config of torchrl-delay-train-policy" in message, message
    assert "unknown key" not in message
    with pytest.raises(ConfigError, match="unknown key 'episode'"):  # a typo stays a typo
        load_config(ExperimentConfig, {"episode": 3})


# ----------------------------------------------------------- 11: whole numbers, never truncated
@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: GRUWorldModel([2.5, 3], hidden_size=8), "block_sizes must be a whole number"),
        (lambda: GRUWorldModel([2, 3], hidden_size=8.7), "hidden_size must be a whole number"),
        (lambda: GRUWorldModel([2, 3], hidden_size=8, num_layers=1.5), "num_layers must be"),
        (lambda: GRUWorldModel([2, 3], hidden_size=8, context_dim=2.5), "context_dim must be"),
        (lambda: DelayChannel(LAYOUT, UniformDelay(0, 3), seed=1.5), "seed must be a whole number"),
        (lambda: make_env(TASK, num_envs=2.5), "num_envs must be a whole number"),
        (lambda: make_env(TASK, num_envs=2, max_steps=2.5), "max_steps must be a whole number"),
        (
            lambda: make_env("mpe/simple_spread_v3", num_envs=2, max_steps=2.5),
            "max_steps must be a whole number",
        ),
    ],
)
def test_non_integral_sizes_steps_and_seeds_are_refused_not_truncated(build, match):
    with pytest.raises(ValueError, match=match):
        build()
    assert GRUWorldModel([2.0, 3], hidden_size=8.0).config()["hidden_size"] == 8  # integral: fine


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: GRUWorldModel([2, 3], hidden_size="8"), r"hidden_size must be a whole number"),
        (lambda: GRUWorldModel(4), r"block_sizes is a list of block sizes"),
        (
            lambda: GRUWorldModel([2, 3], context_dim=4, known_inputs="local"),
            r"got the string 'local'; pass known_inputs=\('local',\)",
        ),
        (lambda: make_env(TASK, num_envs="2"), r"num_envs must be a whole number, got '2'"),
        (lambda: FixedDelay(True), "must be a number or a tensor of numbers, got True"),
        (lambda: DelayChannel(TASK, FixedDelay(1)), r"pass get_layout\('vmas/balance'\)"),
        (
            lambda: BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=1e-3, outputs="variance"),
            r"got the string 'variance'; pass outputs=\('variance',\)",
        ),
        (lambda: parse_method(3), "a method is a string"),
        (
            lambda: SeededTransformedEnv(tiny_env(), DelayChannel(LAYOUT)).set_seed(1.5),
            "SeededTransformedEnv.set_seed: seed must be a whole number",
        ),
    ],
)
def test_a_value_of_the_wrong_kind_is_named_with_the_form_expected(build, match):
    with pytest.raises((TypeError, ValueError)) as err:
        build()
    assert re.search(match, str(err.value)), err.value


def test_integer_types_of_numpy_and_torch_are_whole_numbers():
    import numpy as np

    for value in (np.int64(6), torch.tensor(6)):
        assert DelayChannel(LAYOUT, FixedDelay(3), max_delay=value).max_delay == 6
    assert BeliefFilter(
        LAYOUT, ZeroOrderHold(), process_noise=1e-3, measurement_ratio=np.float32(0.5)
    ).measurement_ratio == pytest.approx(0.5)
    with pytest.raises(ValueError, match=r"seed must be an integer seed in \[0, 2\*\*32 - 1\]"):
        make_env(TASK, num_envs=2, seed=-1)  # named here, not deep inside numpy


# ------------------------------------------------------------------- 12: per-group mappings
def test_a_per_group_mapping_with_a_group_the_layout_lacks_is_refused():
    extra = "names \\['adversary'\\], which is not a group of the layout"
    with pytest.raises(ValueError, match="the delay mapping " + extra):
        DelayChannel(LAYOUT, {"agents": FixedDelay(1), "adversary": FixedDelay(5)})
    with pytest.raises(ValueError, match="the loss mapping " + extra):
        DelayChannel(LAYOUT, FixedDelay(1), {"agents": NoLoss(), "adversary": NoLoss()})
    with pytest.raises(ValueError, match="the model mapping " + extra):
        BeliefFilter(
            LAYOUT, {"agents": ZeroOrderHold(), "adversary": ZeroOrderHold()}, process_noise=1e-3
        )
    with pytest.raises(ValueError, match="the process_noise mapping " + extra):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise={"agents": 1e-3, "adversary": 1e-3})
    # a missing group is named, not a bare KeyError
    with pytest.raises(
        KeyError, match=r"No period for group 'agents'; the mapping has \['agent'\]"
    ):
        DelayChannel(LAYOUT, FixedDelay(1), period={"agent": 2})
    with pytest.raises(KeyError, match=r"No process noise for groups \['agents'\]"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise={"agent": 1e-3})
    assert DelayChannel(LAYOUT, {"agents": FixedDelay(2)}, period={"agents": [1, 2]}).max_delay == 2


def test_a_layout_group_without_blocks_is_refused_by_the_channel():
    bare = GroupLayout("agents", 16, 3, blocks=())
    with pytest.raises(LayoutError, match=r"has no blocks.*leave the group out of the layout"):
        DelayChannel(bare, FixedDelay(1))


# ----------------------------------------------------------------------------- 13: layouts
@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Segment(1.5, 2), "start must be a whole number, got 1.5"),
        (lambda: Segment("0", 2), "start must be a whole number, got '0'"),
        (lambda: Segment(0, 1, period=float("nan")), "period must be a finite number > 0"),
        (lambda: Segment(0, 1, period=math.inf), "period must be a finite number > 0"),
        (
            lambda: Block("b", Segment(0, 2)),
            r"segments must be a tuple of Segment.*\(mind the comma",
        ),
        (lambda: Block("b", ((0, 2),)), r"segments must be Segment objects, got \(0, 2\)"),
        (lambda: Block("b", (Segment(0, 2),), source=3), "source 3 must be 'self'"),
        (lambda: GroupLayout("a", -3, 1, blocks=()), "obs_dim must be >= 1, got -3"),
        (lambda: GroupLayout("a", 4, 0, blocks=()), "n_agents must be >= 1, got 0"),
        (
            lambda: GroupLayout("a", 4, 1, blocks=Block("b", (Segment(0, 2),))),
            "blocks must be a tuple of Block",
        ),
        (
            lambda: GroupLayout("a", 4, 1, local=("pos", 0), blocks=()),
            r"local features are \(name, start, size\) triples, got \('pos', 0\)",
        ),
        (
            lambda: GroupLayout("a", 4, 1, local=("pos", 0, -2), blocks=()),
            "local feature 'pos' size must be >= 1",
        ),
        (
            lambda: ObservationLayout("t", GroupLayout("a", 4, 1, blocks=())),
            "groups must be a tuple of GroupLayout",
        ),
    ],
)
def test_malformed_layouts_are_refused_with_the_form_expected(build, match):
    with pytest.raises(LayoutError, match=match):
        build()


def test_a_finite_circular_period_wraps_and_integral_floats_become_ints():
    # a NaN period (refused above) left the feature unwrapped, an infinite one gave NaN differences
    good = GroupLayout("a", 2, 1, blocks=(Block("rot", (Segment(0, 1, period=math.pi),)),))
    assert good.wrap_difference(torch.tensor([[3.0]])).item() == pytest.approx(3.0 - math.pi)
    assert Segment(0, 2.0).size == 2 and type(Segment(0, 2.0).size) is int


# ------------------------------------------------------------------- 14: settings and configs
@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("fixed:3+max:2", r"never goes below 3 steps.*Raise max:n to at least 3"),
        ("empirical:[0.5,0.5]+max:0", r"reaches 1 steps.*Raise max:n to 1"),
        ("poisson:3+max:300", r"max_delay must be in \[0, 254\]"),
    ],
)
def test_a_buffer_the_channel_would_refuse_fails_when_the_setting_is_parsed(spec, match):
    with pytest.raises(ValueError, match=rf"^setting '{re.escape(spec)}': .*{match}"):
        parse_setting(spec)
    with pytest.raises(ConfigError, match=match):
        load_config(ExperimentConfig, {"settings": [spec]})
    assert parse_setting("poisson:3+max:20").max_delay == 20


def test_a_look_ahead_beyond_the_filters_bound_fails_when_the_method_is_parsed():
    with pytest.raises(ValueError, match="look-ahead is at most 255"):
        parse_method("gru_kalman:a=300")
    assert parse_method("gru_kalman:a=255").lookahead == 255


@pytest.mark.parametrize(
    "field", ["seeds=[0, 0]", "settings=[fixed:3, fixed:3]", "methods=[stale, stale]"]
)
def test_repeated_seeds_settings_or_methods_are_refused(field):
    # a repeated seed was counted as a second sample: "2 seeds", "± 0.00", from one seed
    with pytest.raises(ConfigError, match=r"more than once; give each once"):
        load_config(ExperimentConfig, overrides=[field])


def test_an_unregistered_task_without_an_env_is_refused_with_the_closest_task():
    with pytest.raises(
        ConfigError, match=r"not a registered task \(did you mean 'vmas/balance'\?\)"
    ):
        load_config(ExperimentConfig, ROOT / "configs" / "quickstart.yaml", ["task=vmas/balanc"])


def test_a_mapping_override_of_a_field_that_takes_a_string_or_a_mapping_stays_a_mapping():
    path = "artifacts/world_models/vmas_balance.pt"
    cfg = load_config(ExperimentConfig, overrides=[f"world_model={{agents: {path}}}"])
    assert cfg.world_model == {"agents": path}  # was the string "{agents: ...}"
    assert load_config(ExperimentConfig, overrides=[f"world_model={path}"]).world_model == path
    assert load_config(ExperimentConfig, overrides=["run=123"]).run == "123"
