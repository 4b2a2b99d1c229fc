"""Execution-time cost of the delay channel and the belief filter, measured side by side.

Parts (all in one run, medians over interleaved repeats after a warm-up, inference mode, a fixed
action, ``torch.set_num_threads(--threads)``; the machine and its load average are printed):

* **a** — one environment of mpe2 ``simple_spread`` (3 agents, 18 features, 5 communicated blocks of 2),
  fixed delay 6, GRU of 3 layers × 128: an *authors'-style* loop (the compensator as the RDC
  paper describes it: one filter per agent over its whole observation, a Python loop over
  agents, a full-matrix Kalman update with an explicit inverse and a roll-out of ``d`` GRU steps every
  control step) against this project's :class:`~torchrl_delay.channel.DelayChannel` +
  :class:`~torchrl_delay.filtering.BeliefFilter` (an untrained
  :class:`~torchrl_delay.world_model.GRUWorldModel` of the same size: cost does not depend on weights),
  measured as the extra time of an ``env.step`` over the bare step (so the channel is included);
  beside it the same filter with ``rollout="propagated"`` (one GRU step per stream and control step,
  the delayed correction carried to now through the identity Jacobian), both ratios from one run.
  The *GRU floor* replays each filter's model calls as bare ``nn.GRUCell`` layers (as in part b), and
  the *bound* authors' / (channel + floor) is the best ratio any filter doing those GRU steps could
  reach: with one stream per (receiver, block), the exact roll-out runs ``d`` steps on 15 streams
  where the authors' loop runs ``d + 1`` steps on 3 full-observation filters.
* **b** — VMAS ``balance`` (3 agents, 2 blocks of 6) at 1, 64, 1024 and 4096 envs, delay U[3, 9] with
  10 % Gilbert–Elliott loss (bursts of 3), ``max_delay`` 12: throughput (agent-steps/s) and overhead over
  the bare env step of a no-op transform (``TransformedEnv``'s own cost, the floor of any transform),
  the channel alone (with and without the ``packets`` output), + the damped
  kinematic filter, + the GRU filter (the shipped ``artifacts/world_models/vmas_balance.pt``, 1 × 64),
  + the GRU filter with ``rollout="propagated"``.
  The *compute floor* replays the GRU filter's own model calls (the same batch sizes, i.e. the same
  number of GRU steps on the same streams) as a bare loop of ``nn.GRUCell`` layers; the filter's cost is
  compared with it. The average number of model (GRU) steps per stream per control step is given for a
  fixed delay 6, the uniform delay and the uniform delay with 30 % Bernoulli loss (``max_delay`` 12).
* **c** — how the cost of part a grows with ``max_delay`` (1, 6, 12, 24; fixed delay = ``max_delay``)
  and with the GRU hidden size (32, 64, 128, 256, 3 layers, delay 6), with the authors'-style loop
  beside it.

* **f** — the reference's shapes: one environment of mpe2 ``simple_tag`` (3 predators, 6 blocks of
  2 features), per-block and joint (one stream per receiver) untrained GRU world models of 3 × 128 and
  3 × 512, fixed delays 6 and 12, exact and propagated roll-outs, against the authors'-style loop of
  the same GRU size, with each filter's GRU floor, the rest of its cost (ours − floor: the channel, the
  filter's bookkeeping, the model's head and normalisation) and the bound. *Decision*: the anchor is
  our re-statement of the authors' loop, not their code (it is leaner than their module: no numpy
  round trips), so the ratios are conservative.

* **e** — the paper's runtime experiment: on each of the six tasks, one environment with the task's
  shipped world model(s) (``configs/paper/<task>.yaml``), fixed delay 6: ms per control step of the
  channel + GRU–Kalman filter over the bare env step (exact and propagated roll-outs), against the
  paper's reported ~7 ms per step at delay 6.

Results go to ``outputs/benchmarks/execution_cost.json`` and ``.md`` (``--out``). Run::

    python benchmarks/execution_cost.py                 # everything (~10 min on 2 cores)
    python benchmarks/execution_cost.py --quick         # fewer steps and sizes (~2 min)
    python benchmarks/execution_cost.py --parts a,b --envs 1 1024
    python benchmarks/execution_cost.py --parts e --out outputs/paper/runtime   # the six tasks
    python benchmarks/execution_cost.py --parts f      # the reference's shapes (~5 min)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
import yaml
from torch import nn
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from torchrl_delay.channel import (
    BernoulliLoss,
    DelayChannel,
    FixedDelay,
    GilbertElliottLoss,
    UniformDelay,
)
from torchrl_delay.envs import make_env, resolve_env_factory, resolve_layout
from torchrl_delay.experiments.runner import _load_world_models
from torchrl_delay.filtering import BeliefFilter, DampedKinematic
from torchrl_delay.layouts import get_layout
from torchrl_delay.world_model import GRUWorldModel, load_world_model

MPE = "mpe/simple_spread_v3"
TAG = "mpe/simple_tag_v3"
BALANCE = "vmas/balance"
ROOT = Path(__file__).resolve().parents[1]
BALANCE_MODEL = ROOT / "artifacts/world_models/vmas_balance.pt"
PAPER_MS = 7.0  # the paper's filter cost per control step at delay 6


# ----------------------------------------------------------------------------- the anchor
class AuthorsStyleFilter:
    """One full-observation GRU-Kalman filter per agent, in Python loops (the performance anchor).

    Per agent and control step: one GRU step to the packet's stamp, a full-matrix Kalman update with
    an explicit inverse, then a roll-out of ``delay`` GRU steps from the verified state to now.
    """

    def __init__(
        self, n_agents: int, obs_dim: int, hidden: int = 128, layers: int = 3, delay: int = 6
    ) -> None:
        self.n, self.d, self.delay = n_agents, obs_dim, delay
        self.gru = nn.GRU(obs_dim, hidden, layers, batch_first=True)
        self.norm, self.head = nn.LayerNorm(hidden), nn.Linear(hidden, obs_dim)
        self.Q, self.R = 0.05 * torch.eye(obs_dim), 0.02 * torch.eye(obs_dim)
        self.x = [torch.zeros(obs_dim) for _ in range(n_agents)]
        self.P = [torch.eye(obs_dim) for _ in range(n_agents)]
        self.h = [torch.zeros(layers, 1, hidden) for _ in range(n_agents)]

    def _gru_step(self, x, h):
        out, h = self.gru(x.view(1, 1, -1), h)
        return x + self.head(self.norm(out[0, 0])), h

    def step(self, packets: list[torch.Tensor]) -> list[torch.Tensor]:
        estimates = []
        for i in range(self.n):  # one filter per agent
            x_pred, h = self._gru_step(self.x[i], self.h[i])
            P_pred = self.P[i] + self.Q
            gain = P_pred @ torch.linalg.inv(P_pred + self.R)
            self.x[i] = x_pred + gain @ (packets[i] - x_pred)
            self.P[i] = (torch.eye(self.d) - gain) @ P_pred
            self.h[i] = h
            x, hr = self.x[i], h
            for _ in range(self.delay):  # roll out d steps from the verified state, every step
                x, hr = self._gru_step(x, hr)
            estimates.append(x)
        return estimates


# ----------------------------------------------------------------------------- timing
def interleaved_ms(fns: dict[str, Callable[[], None]], steps: int, repeats: int) -> dict:
    """Median ms per call of each function; the repeats interleave, so machine load hits all alike."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            for _ in range(steps):
                fn()
            times[name].append(1e3 * (time.perf_counter() - start) / steps)
    return {name: statistics.median(t) for name, t in times.items()}


def env_stepper(env: EnvBase) -> Callable[[], None]:
    """A closure doing one ``step_and_maybe_reset`` of ``env`` with a fixed (zero) action."""
    action = env.full_action_spec.zero()
    state = {"td": env.reset()}

    def fn() -> None:
        td = state["td"]
        td.update(action)
        _, state["td"] = env.step_and_maybe_reset(td)

    return fn


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "loadavg_start": os.getloadavg(),
    }


# ----------------------------------------------------------------------------- part a / c
def mpe_envs(delay: int, model: GRUWorldModel, device: str, task: str = MPE) -> dict[str, EnvBase]:
    layout = get_layout(task)

    def base():
        return make_env(task, seed=0, max_steps=10_000, device=device)

    return {
        "bare": base(),
        "channel": TransformedEnv(base(), DelayChannel(layout, FixedDelay(delay))),
        "channel+gru": TransformedEnv(
            base(), Compose(DelayChannel(layout, FixedDelay(delay)), BeliefFilter(layout, model))
        ),
        "channel+gru_prop": TransformedEnv(
            base(),
            Compose(
                DelayChannel(layout, FixedDelay(delay)),
                BeliefFilter(layout, model, rollout="propagated"),
            ),
        ),
    }


def gru_model(block_sizes, hidden: int, layers: int, joint: bool = False) -> GRUWorldModel:
    model = GRUWorldModel(
        block_sizes=block_sizes, hidden_size=hidden, num_layers=layers, joint=joint
    ).eval()
    model.q.fill_(1e-3)  # any Q: the cost does not depend on it
    return model


def mpe_case(
    delay: int,
    hidden: int,
    layers: int,
    steps: int,
    repeats: int,
    device: str,
    task: str = MPE,
    joint: bool = False,
) -> dict:
    """One MPE-sized comparison: authors' loop vs channel (+ GRU filter) over the bare env step
    (the first group of ``task``'s layout; ``joint``: one stream per receiver)."""
    g = get_layout(task).groups[0]
    torch.manual_seed(0)
    envs = mpe_envs(delay, gru_model(g.block_sizes, hidden, layers, joint), device, task)
    authors = AuthorsStyleFilter(g.n_agents, g.obs_dim, hidden=hidden, layers=layers, delay=delay)
    packets = [torch.randn(g.obs_dim) for _ in range(g.n_agents)]
    fns = {name: env_stepper(env) for name, env in envs.items()}
    fns["authors"] = lambda: authors.step(packets)
    interleaved_ms(fns, 20, 1)  # warm-up
    states = {
        name: next(iter(envs[name].transform[-1]._state.values()))
        for name in ("channel+gru", "channel+gru_prop")
    }
    before = {name: (st.model_steps, st.stream_steps) for name, st in states.items()}
    traces = {name: [] for name in states}
    for name, trace in traces.items():
        envs[name].transform[-1].trace_model_batches = trace
    ms = interleaved_ms(fns, steps, repeats)
    for name in traces:
        envs[name].transform[-1].trace_model_batches = None
    # the compute floor: the same GRU steps on the same streams as bare nn.GRUCell layers
    model = envs["channel+gru"].transform[-1].model_of(g)
    s_all = g.n_agents * model.k
    floor = {
        name: bare_cell_floor(model, trace, s_all, 3) / (steps * repeats)
        for name, trace in traces.items()
    }
    per_stream = {
        name: (st.model_steps - before[name][0]) / max(1, st.stream_steps - before[name][1])
        for name, st in states.items()
    }
    ours = ms["channel+gru"] - ms["bare"]
    prop = ms["channel+gru_prop"] - ms["bare"]
    return {
        "task": task,
        "joint": joint,
        "delay": delay,
        "max_delay": delay,
        "hidden": hidden,
        "layers": layers,
        "bare_ms": ms["bare"],
        "authors_ms": ms["authors"],
        "channel_ms": ms["channel"] - ms["bare"],
        "channel_gru_ms": ours,
        "gru_filter_ms": ms["channel+gru"] - ms["channel"],
        "ratio_authors_over_ours": ms["authors"] / ours if ours > 0 else float("inf"),
        "model_steps_per_stream": per_stream["channel+gru"],
        "channel_gru_prop_ms": prop,
        "gru_prop_filter_ms": ms["channel+gru_prop"] - ms["channel"],
        "ratio_authors_over_prop": ms["authors"] / prop if prop > 0 else float("inf"),
        "prop_model_steps_per_stream": per_stream["channel+gru_prop"],
        "gru_floor_ms": floor["channel+gru"],
        "gru_prop_floor_ms": floor["channel+gru_prop"],
        # the best ratio any filter doing these GRU steps behind this channel could reach
        "bound_authors_over_ours": ms["authors"]
        / (ms["channel"] - ms["bare"] + floor["channel+gru"]),
        "bound_authors_over_prop": ms["authors"]
        / (ms["channel"] - ms["bare"] + floor["channel+gru_prop"]),
    }


# ----------------------------------------------------------------------------- part e
def task_runtime(task_config: Path, steps: int, repeats: int, device: str) -> dict:
    """ms per control step of channel + GRU–Kalman (exact, propagated) over the bare step, delay 6."""
    with open(task_config) as f:
        cfg = yaml.safe_load(f)
    # a registered task, or your own env (task: null, env, layout) as the runner reads them
    task = cfg.get("task")
    layout = resolve_layout(cfg.get("layout") or task)
    factory = resolve_env_factory(cfg.get("env") or task)
    model = _load_world_models(cfg["world_model"], task, layout)
    models = model if isinstance(model, dict) else {g.group: model for g in layout.groups}
    task = task or layout.task

    def env(rollout=None):
        base = factory(num_envs=1, seed=0, max_steps=10_000).to(device)
        if rollout is None:
            return base
        return TransformedEnv(
            base,
            Compose(
                DelayChannel(layout, FixedDelay(6)), BeliefFilter(layout, model, rollout=rollout)
            ),
        )

    envs = {"bare": env(), "exact": env("exact"), "propagated": env("propagated")}
    fns = {name: env_stepper(e) for name, e in envs.items()}
    interleaved_ms(fns, 20, 1)  # warm-up
    ms = interleaved_ms(fns, steps, repeats)
    m0 = next(iter(models.values()))
    return {
        "task": task if "run" not in cfg else f"{task} [{cfg['run']}]",
        "streams": sum(
            g.n_agents * g.n_blocks if g.n_agents else g.n_blocks for g in layout.groups
        ),
        "gru": f"{m0.num_layers} x {m0.hidden_size}",
        "bare_ms": ms["bare"],
        "exact_ms": ms["exact"] - ms["bare"],
        "propagated_ms": ms["propagated"] - ms["bare"],
        "paper_ms": PAPER_MS,
    }


# ----------------------------------------------------------------------------- part b
class NoOpTransform(Transform):
    """A transform that does nothing: what ``TransformedEnv`` itself adds to a step (the floor of
    every transform's overhead, measured beside the channel)."""

    def _step(self, tensordict, next_tensordict):
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        return tensordict_reset


def balance_channel(num_envs: int, delay, loss, emit_packets: bool = True, device: str = "cpu"):
    return DelayChannel(
        get_layout(BALANCE), delay, loss, max_delay=12, emit_packets=emit_packets, seed=0
    )


def bare_cell_floor(model: GRUWorldModel, trace: list[int], s_max: int, repeats: int) -> float:
    """ms to replay ``trace`` (the GRU filter's model batch sizes) with bare ``nn.GRUCell`` layers.

    This is the compute floor: the same GRU steps on the same numbers of streams, with no filter
    logic, gathers, normalisation or head around them.
    """
    dev = model.valid.device
    cells = []
    for layer in range(model.num_layers):
        cell = nn.GRUCell(
            model.gru.input_size if layer == 0 else model.hidden_size, model.hidden_size
        )
        with torch.no_grad():
            for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
                getattr(cell, name).copy_(getattr(model.gru, f"{name}_l{layer}"))
        cells.append(cell.to(dev))
    x = torch.randn(s_max, model.gru.input_size, device=dev)
    hs = [torch.zeros(s_max, model.hidden_size, device=dev) for _ in cells]

    def replay() -> None:
        for b in trace:
            inp = x[:b]
            for layer, cell in enumerate(cells):
                inp = cell(inp, hs[layer][:b])

    replay()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        replay()
        times.append(1e3 * (time.perf_counter() - start))
    return statistics.median(times)


def balance_case(num_envs: int, steps: int, repeats: int, device: str) -> dict:
    layout = get_layout(BALANCE)
    gru = load_world_model(BALANCE_MODEL, task=BALANCE).to(device)
    delay, loss = UniformDelay(3, 9), GilbertElliottLoss.from_rate(0.1, 3.0)

    def base():
        return make_env(BALANCE, num_envs=num_envs, seed=0, max_steps=200, device=device)

    def chan(emit=True):
        return balance_channel(num_envs, delay, loss, emit)

    envs = {
        "bare": base(),
        "noop_transform": TransformedEnv(base(), NoOpTransform()),
        "channel": TransformedEnv(base(), chan()),
        "channel_no_packets": TransformedEnv(base(), chan(False)),
        "channel+kinematic": TransformedEnv(
            base(),
            Compose(chan(), BeliefFilter(layout, DampedKinematic(0.5), process_noise=1e-3)),
        ),
        "channel+gru": TransformedEnv(base(), Compose(chan(), BeliefFilter(layout, gru))),
        "channel+gru_prop": TransformedEnv(
            base(), Compose(chan(), BeliefFilter(layout, gru, rollout="propagated"))
        ),
    }
    fns = {name: env_stepper(env) for name, env in envs.items()}
    interleaved_ms(fns, min(steps, 10), 1)  # warm-up
    filt = envs["channel+gru"].transform[-1]
    prop = envs["channel+gru_prop"].transform[-1]
    filt.trace_model_batches = trace = []
    prop.trace_model_batches = trace_prop = []
    ms = interleaved_ms(fns, steps, repeats)
    filt.trace_model_batches = prop.trace_model_batches = None
    n_agents = layout["agents"].n_agents
    row: dict = {"num_envs": num_envs, "steps": steps, "repeats": repeats}
    for name, t in ms.items():
        row[f"{name}_ms"] = t
        row[f"{name}_agent_steps_per_s"] = 1e3 * num_envs * n_agents / t
        if name != "bare":
            row[f"{name}_overhead_pct"] = 100.0 * (t - ms["bare"]) / ms["bare"]
    # the compute floor: the same model calls per control step (trace of all repeats, averaged)
    control_steps = steps * repeats
    s_all = num_envs * n_agents * layout["agents"].n_blocks
    floor_total = bare_cell_floor(gru, trace, s_all, 3)
    row["gru_floor_ms"] = floor_total / control_steps
    row["gru_filter_ms"] = ms["channel+gru"] - ms["channel"]
    row["gru_filter_vs_floor"] = row["gru_floor_ms"] / row["gru_filter_ms"]
    row["gru_steps_per_stream"] = sum(trace) / (control_steps * s_all)
    row["gru_prop_filter_ms"] = ms["channel+gru_prop"] - ms["channel"]
    row["gru_prop_steps_per_stream"] = sum(trace_prop) / (control_steps * s_all)
    row["gru_prop_speedup"] = row["gru_filter_ms"] / row["gru_prop_filter_ms"]
    return row


def steps_per_stream(num_envs: int, steps: int, device: str) -> dict:
    """Average model steps per stream per control step of the GRU filter, three channel settings."""
    layout = get_layout(BALANCE)
    gru = load_world_model(BALANCE_MODEL, task=BALANCE).to(device)
    settings = {
        "fixed 6": (FixedDelay(6), None),
        "uniform [3, 9]": (UniformDelay(3, 9), None),
        "uniform [3, 9] + 30 % loss": (UniformDelay(3, 9), BernoulliLoss(0.3)),
    }
    out = {}
    for name, (delay, loss) in settings.items():
        env = TransformedEnv(
            make_env(BALANCE, num_envs=num_envs, seed=0, max_steps=200, device=device),
            Compose(balance_channel(num_envs, delay, loss), BeliefFilter(layout, gru)),
        )
        fn = env_stepper(env)
        for _ in range(20):  # past the episode start
            fn()
        st = next(iter(env.transform[-1]._state.values()))
        m0, s0 = st.model_steps, st.stream_steps
        for _ in range(steps):
            fn()
        # what a batched walk of every stream from the batch's oldest new packet would cost
        out[name] = (st.model_steps - m0) / (st.stream_steps - s0)
    return out


# ----------------------------------------------------------------------------- report
def markdown(res: dict) -> str:
    lines = ["# Execution cost (benchmarks/execution_cost.py)", ""]
    m = res["machine"]
    lines.append(
        f"Machine: {m['platform']}, {m['processor']}, {m['cpu_count']} CPUs, torch {m['torch']}, "
        f"{m['threads']} thread(s); medians of interleaved repeats (compare ratios across machines)."
    )
    if "a" in res:
        a = res["a"]
        lines += [
            "",
            "## a. One env, 3 agents, delay 6, GRU 3 x 128 (ms per control step)",
            "",
            "| rollout | authors' loop | channel | channel + GRU filter | GRU filter alone | ratio | "
            "GRU steps/stream | GRU floor | bound |",
            "|---|---|---|---|---|---|---|---|---|",
            f"| exact | {a['authors_ms']:.3f} | {a['channel_ms']:.3f} | {a['channel_gru_ms']:.3f} | "
            f"{a['gru_filter_ms']:.3f} | {a['ratio_authors_over_ours']:.1f}x | "
            f"{a['model_steps_per_stream']:.2f} | {a.get('gru_floor_ms', math.nan):.3f} | "
            f"{a.get('bound_authors_over_ours', math.nan):.1f}x |",
        ]
        if "channel_gru_prop_ms" in a:
            lines.append(
                f"| propagated | (same run) | {a['channel_ms']:.3f} | {a['channel_gru_prop_ms']:.3f} | "
                f"{a['gru_prop_filter_ms']:.3f} | {a['ratio_authors_over_prop']:.1f}x | "
                f"{a['prop_model_steps_per_stream']:.2f} | {a.get('gru_prop_floor_ms', math.nan):.3f} | "
                f"{a.get('bound_authors_over_prop', math.nan):.1f}x |"
            )
        lines += [
            "",
            "GRU floor: the same GRU steps on the same streams as bare `nn.GRUCell` layers (no filter "
            "logic, head or normalisation); bound: authors' loop / (channel + GRU floor), the best "
            "ratio any filter running these GRU steps behind this channel could reach.",
        ]
    if "b" in res:
        lines += [
            "",
            "## b. VMAS balance, U[3, 9] + 10 % GE loss, max_delay 12",
            "",
            "| envs | bare ms | no-op transform | channel | no packets | + kinematic | + GRU | "
            "agent-steps/s (GRU) | "
            "GRU filter ms | floor ms | floor/filter | GRU steps/stream | + GRU propagated | "
            "propagated filter ms | exact/propagated | propagated GRU steps/stream |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in res["b"]["rows"]:
            prop = (
                (
                    f" {r['channel+gru_prop_overhead_pct']:+.0f} % | {r['gru_prop_filter_ms']:.2f} | "
                    f"{r['gru_prop_speedup']:.1f}x | {r['gru_prop_steps_per_stream']:.2f} |"
                )
                if "gru_prop_filter_ms" in r
                else " | | | |"
            )
            lines.append(
                f"| {r['num_envs']} | {r['bare_ms']:.2f} | "
                f"{r.get('noop_transform_overhead_pct', math.nan):+.0f} % | "
                f"{r['channel_overhead_pct']:+.0f} % | "
                f"{r['channel_no_packets_overhead_pct']:+.0f} % | "
                f"{r['channel+kinematic_overhead_pct']:+.0f} % | {r['channel+gru_overhead_pct']:+.0f} % | "
                f"{r['channel+gru_agent_steps_per_s']:.0f} | {r['gru_filter_ms']:.2f} | "
                f"{r['gru_floor_ms']:.2f} | {r['gru_filter_vs_floor']:.2f} | "
                f"{r['gru_steps_per_stream']:.2f} |" + prop
            )
        sp = res["b"].get("steps_per_stream")
        if sp:
            lines += [
                "",
                f"GRU steps per stream per control step ({res['b']['steps_envs']} envs):",
                "",
            ]
            lines += [f"- {k}: {v:.2f}" for k, v in sp.items()]
    if "c" in res:
        lines += [
            "",
            "## c. Growth (1 env MPE, 3 agents; ms per control step)",
            "",
            "| max_delay | hidden | authors' loop | channel + GRU filter | ratio | propagated | "
            "ratio (propagated) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in res["c"]:
            lines.append(
                f"| {r['max_delay']} | {r['layers']} x {r['hidden']} | {r['authors_ms']:.3f} | "
                f"{r['channel_gru_ms']:.3f} | {r['ratio_authors_over_ours']:.1f}x | "
                f"{r.get('channel_gru_prop_ms', float('nan')):.3f} | "
                f"{r.get('ratio_authors_over_prop', float('nan')):.1f}x |"
            )
    if "f" in res:
        lines += [
            "",
            "## f. The reference's shapes: 1 env of mpe/simple_tag_v3 (3 predators, 6 blocks of 2), "
            "ms per control step",
            "",
            "Ours = channel + GRU filter over the bare env step (the channel included); ratio = "
            "authors' loop / ours; GRU floor = the filter's own model calls replayed as bare "
            "`nn.GRUCell` layers; rest = ours - GRU floor (channel, filter bookkeeping, head and "
            "normalisation); bound = authors' loop / (channel + GRU floor).",
            "",
            "| streams | GRU | delay | authors' loop | exact | ratio | GRU floor | rest | bound | "
            "propagated | ratio | GRU floor | rest | bound |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in res["f"]:
            lines.append(
                f"| {'joint' if r['joint'] else 'per-block'} | {r['layers']} x {r['hidden']} | "
                f"{r['delay']} | {r['authors_ms']:.2f} | {r['channel_gru_ms']:.2f} | "
                f"{r['ratio_authors_over_ours']:.1f}x | {r['gru_floor_ms']:.2f} | "
                f"{r['channel_gru_ms'] - r['gru_floor_ms']:.2f} | "
                f"{r['bound_authors_over_ours']:.1f}x | {r['channel_gru_prop_ms']:.2f} | "
                f"{r['ratio_authors_over_prop']:.1f}x | {r['gru_prop_floor_ms']:.2f} | "
                f"{r['channel_gru_prop_ms'] - r['gru_prop_floor_ms']:.2f} | "
                f"{r['bound_authors_over_prop']:.1f}x |"
            )
        ch = statistics.median(r["channel_ms"] for r in res["f"])
        lines += ["", f"The channel alone: {ch:.2f} ms per control step (median over the rows)."]
    if "e" in res:
        lines += [
            "",
            "## e. The six tasks: channel + GRU–Kalman filter per control step, 1 env, delay 6",
            "",
            f"Shipped world models (`configs/paper/<task>.yaml`); the paper reports about {PAPER_MS:.0f} ms "
            "per step at delay 6.",
            "",
            "| task | streams | GRU | bare step ms | exact ms | propagated ms | paper / exact | "
            "paper / propagated |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in res["e"]:
            lines.append(
                f"| {r['task']} | {r['streams']} | {r['gru']} | {r['bare_ms']:.2f} | "
                f"{r['exact_ms']:.2f} | {r['propagated_ms']:.2f} | "
                f"{r['paper_ms'] / r['exact_ms']:.1f}x | {r['paper_ms'] / r['propagated_ms']:.1f}x |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--parts", default="a,b,c", help="comma-separated subset of a,b,c,e,f")
    parser.add_argument("--quick", action="store_true", help="fewer steps, repeats and sizes")
    parser.add_argument("--envs", type=int, nargs="+", default=None, help="part b batch sizes")
    parser.add_argument("--steps", type=int, default=None, help="steps per repeat (part a, c)")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="outputs/benchmarks/execution_cost", help="json/md stem")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    parts = set(args.parts.split(","))
    quick = args.quick
    steps = args.steps or (60 if quick else 200)
    repeats = args.repeats or (3 if quick else 5)
    envs = args.envs or ([1, 1024] if quick else [1, 64, 1024, 4096])
    res: dict = {"machine": machine(), "args": vars(args)}
    print(json.dumps(res["machine"]))
    with torch.inference_mode():
        if "a" in parts:
            res["a"] = a = mpe_case(6, 128, 3, steps, repeats, args.device)
            print(
                f"[a] authors' loop {a['authors_ms']:.3f} ms | channel {a['channel_ms']:.3f} | "
                f"channel+GRU {a['channel_gru_ms']:.3f} (filter {a['gru_filter_ms']:.3f}) | "
                f"ratio {a['ratio_authors_over_ours']:.1f}x | GRU steps/stream "
                f"{a['model_steps_per_stream']:.2f}"
            )
            print(
                f"[a] propagated: channel+GRU {a['channel_gru_prop_ms']:.3f} ms (filter "
                f"{a['gru_prop_filter_ms']:.3f}) | ratio {a['ratio_authors_over_prop']:.1f}x | GRU "
                f"steps/stream {a['prop_model_steps_per_stream']:.2f}"
            )
        if "b" in parts:
            rows = []
            for n in envs:
                s = max(10, min(steps, 20_000 // n))
                row = balance_case(n, s, repeats if n < 4096 else min(repeats, 3), args.device)
                rows.append(row)
                print(
                    f"[b] {n:>5} envs: bare {row['bare_ms']:.2f} ms | no-op transform "
                    f"{row['noop_transform_overhead_pct']:+.1f} % | channel "
                    f"{row['channel_overhead_pct']:+.1f} % (no packets "
                    f"{row['channel_no_packets_overhead_pct']:+.1f} %) | +kinematic "
                    f"{row['channel+kinematic_overhead_pct']:+.1f} % | +GRU "
                    f"{row['channel+gru_overhead_pct']:+.1f} % ({row['channel+gru_agent_steps_per_s']:.0f}"
                    f" agent-steps/s) | GRU filter {row['gru_filter_ms']:.2f} ms vs floor "
                    f"{row['gru_floor_ms']:.2f} ms ({row['gru_filter_vs_floor']:.2f}) | "
                    f"{row['gru_steps_per_stream']:.2f} GRU steps/stream"
                )
                print(
                    f"[b] {n:>5} envs, propagated: +GRU {row['channel+gru_prop_overhead_pct']:+.1f} % "
                    f"({row['channel+gru_prop_agent_steps_per_s']:.0f} agent-steps/s) | GRU filter "
                    f"{row['gru_prop_filter_ms']:.2f} ms ({row['gru_prop_speedup']:.1f}x faster than "
                    f"exact) | {row['gru_prop_steps_per_stream']:.2f} GRU steps/stream"
                )
            sp_envs = 64 if quick else 1024
            res["b"] = {
                "rows": rows,
                "steps_envs": sp_envs,
                "steps_per_stream": steps_per_stream(sp_envs, 30 if quick else 100, args.device),
            }
            print(
                f"[b] GRU steps per stream per control step ({sp_envs} envs): {res['b']['steps_per_stream']}"
            )
        if "c" in parts:
            cases = [(d, 128) for d in (1, 6, 12, 24)] + [(6, h) for h in (32, 64, 256)]
            if quick:
                cases = [(1, 128), (24, 128), (6, 32), (6, 256)]
            res["c"] = []
            for d, h in cases:
                r = mpe_case(d, h, 3, max(20, steps // 2), repeats, args.device)
                res["c"].append(r)
                print(
                    f"[c] max_delay {d:>2}, hidden {h:>3}: authors {r['authors_ms']:.3f} ms | "
                    f"ours {r['channel_gru_ms']:.3f} ms | ratio {r['ratio_authors_over_ours']:.1f}x | "
                    f"propagated {r['channel_gru_prop_ms']:.3f} ms ({r['ratio_authors_over_prop']:.1f}x)"
                )
        if "f" in parts:
            res["f"] = []
            cases = (
                [(128, 6), (512, 6), (512, 12)]
                if quick
                else [(128, 6), (128, 12), (512, 6), (512, 12)]
            )
            for joint in (False, True):
                for h, d in cases:
                    r = mpe_case(d, h, 3, max(20, steps // 4), repeats, args.device, TAG, joint)
                    res["f"].append(r)
                    print(
                        f"[f] {'joint' if joint else 'per-block'} 3 x {h}, delay {d}: authors "
                        f"{r['authors_ms']:.2f} ms | exact {r['channel_gru_ms']:.2f} ms "
                        f"({r['ratio_authors_over_ours']:.1f}x, bound "
                        f"{r['bound_authors_over_ours']:.1f}x) | propagated "
                        f"{r['channel_gru_prop_ms']:.2f} ms ({r['ratio_authors_over_prop']:.1f}x, "
                        f"bound {r['bound_authors_over_prop']:.1f}x)"
                    )
        if "e" in parts:
            res["e"] = []
            for cfg in sorted((ROOT / "configs/paper").glob("*.yaml")):
                r = task_runtime(cfg, max(20, steps // 2), repeats, args.device)
                res["e"].append(r)
                print(
                    f"[e] {r['task']}: bare {r['bare_ms']:.2f} ms | exact +{r['exact_ms']:.2f} ms | "
                    f"propagated +{r['propagated_ms']:.2f} ms (paper {PAPER_MS} ms)"
                )
    res["machine"]["loadavg_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=2))
    out.with_suffix(".md").write_text(markdown(res))
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
