"""Filter cost per control step at delay 6 on an MPE-Spread-sized problem, measured side by side.

Two implementations estimate the same thing for 3 agents (MPE simple_spread: 18 features per agent,
5 communicated blocks of 2), with a GRU of the same size (3 layers, hidden 128):

* **authors' style** (the reference code described in ``../shared/references.md``): one filter per
  agent over its whole observation vector, a Python loop over agents, a full-matrix Kalman update with
  an explicit inverse, and a roll-out of ``d`` GRU steps from the verified state every control step;
* **this project**: :class:`~torchrl_delay.channel.DelayChannel` + :class:`~torchrl_delay.filtering.BeliefFilter`
  with a :class:`~torchrl_delay.world_model.GRUWorldModel` (untrained: the cost does not depend on the
  weights), batched over agents and blocks, measured as the extra time of an ``env.step`` of the real
  mpe2 env over the bare step (so the channel is included).

Medians over repeats after a warm-up, inference mode, 1 thread. Run::

    python benchmarks/filter_cost.py [--delay 6] [--steps 200]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch
from torch import nn
from torchrl.envs import Compose, TransformedEnv

from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.envs import make_env, task_layout
from torchrl_delay.filtering import BeliefFilter
from torchrl_delay.world_model import GRUWorldModel

TASK = "mpe/simple_spread_v3"


class AuthorsStyleFilter:
    """One full-observation GRU-Kalman filter per agent, in Python loops (the performance anchor)."""

    def __init__(
        self, n_agents: int, obs_dim: int, hidden: int = 128, layers: int = 3, delay: int = 6
    ):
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
            # predict to the packet's stamp and update (full matrices, explicit inverse)
            x_pred, h = self._gru_step(self.x[i], self.h[i])
            P_pred = self.P[i] + self.Q
            gain = P_pred @ torch.linalg.inv(P_pred + self.R)
            self.x[i] = x_pred + gain @ (packets[i] - x_pred)
            self.P[i] = (torch.eye(self.d) - gain) @ P_pred
            self.h[i] = h
            # roll out d steps from the verified state to now (every control step)
            x, hr = self.x[i], h
            for _ in range(self.delay):
                x, hr = self._gru_step(x, hr)
            estimates.append(x)
        return estimates


def median_ms(fn, repeats: int, steps: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            fn()
        times.append((time.perf_counter() - start) / steps)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--delay", type=int, default=6)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    layout = task_layout(TASK)
    g = layout["agent"]
    model = GRUWorldModel(block_sizes=g.block_sizes, hidden_size=128, num_layers=3)
    model.q.fill_(1e-3)  # any Q: the cost does not depend on it
    envs = {
        "bare": make_env(TASK, seed=0, max_steps=10_000),
        "channel": TransformedEnv(
            make_env(TASK, seed=0, max_steps=10_000), DelayChannel(layout, FixedDelay(args.delay))
        ),
        "ours": TransformedEnv(
            make_env(TASK, seed=0, max_steps=10_000),
            Compose(DelayChannel(layout, FixedDelay(args.delay)), BeliefFilter(layout, model)),
        ),
    }
    action_spec = envs["bare"].full_action_spec
    tds = {}
    for name, env in envs.items():
        tds[name] = env.reset()

    def stepper(name):
        env = envs[name]

        def fn():
            td = tds[name]
            td.update(action_spec.zero())
            _, tds[name] = env.step_and_maybe_reset(td)

        return fn

    authors = AuthorsStyleFilter(g.n_agents, g.obs_dim, delay=args.delay)
    packets = [torch.randn(g.obs_dim) for _ in range(g.n_agents)]
    with torch.inference_mode():
        for name in envs:  # warm-up
            for _ in range(20):
                stepper(name)()
        for _ in range(20):
            authors.step(packets)
        bare = median_ms(stepper("bare"), args.repeats, args.steps)
        channel_total = median_ms(stepper("channel"), args.repeats, args.steps)
        ours_total = median_ms(stepper("ours"), args.repeats, args.steps)
        theirs = median_ms(lambda: authors.step(packets), args.repeats, args.steps)
    ours = ours_total - bare
    print(
        f"machine: {platform.machine()}, torch {torch.__version__}, 1 thread; {TASK}, 3 agents, delay {args.delay}"
    )
    print(f"  bare env step                                 {bare:8.3f} ms")
    print(f"  authors' style filter (per agent, loops, inv)  {theirs:8.3f} ms / control step")
    print(
        f"  this project: channel alone                    {channel_total - bare:8.3f} ms / control step"
    )
    print(
        f"  this project: channel + GRU belief filter      {ours:8.3f} ms / control step (env step {ours_total:.3f})"
    )
    print(f"  ratio authors' / ours                          {theirs / ours:8.1f} x")


if __name__ == "__main__":
    main()
