"""The MLP settings shared by the algorithms' networks, and the multi-agent MLP they build.

Example:
    >>> net = multi_agent_mlp(MLPConfig(num_cells=[16]), n_in=4, n_out=2, n_agents=3)
    >>> import torch
    >>> net(torch.zeros(5, 3, 4)).shape
    torch.Size([5, 3, 2])
"""

from __future__ import annotations

from torch import nn
from torchrl.modules import MultiAgentMLP

from torchrl_delay.policies.configs import MLPConfig

__all__ = ["ACTIVATIONS", "MLPConfig", "multi_agent_mlp"]

#: activation name -> module class
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "silu": nn.SiLU,
}


def multi_agent_mlp(
    cfg: MLPConfig, n_in: int, n_out: int, n_agents: int, centralised: bool = False
) -> MultiAgentMLP:
    """A :class:`~torchrl.modules.MultiAgentMLP` with parameters shared by the agents.

    ``centralised=False``: each agent's output reads its own ``n_in`` inputs; ``True``: every
    agent's output reads all agents' inputs.
    """
    return MultiAgentMLP(
        n_agent_inputs=n_in,
        n_agent_outputs=n_out,
        n_agents=n_agents,
        centralised=centralised,
        share_params=True,
        depth=len(cfg.num_cells),
        num_cells=list(cfg.num_cells),
        activation_class=ACTIVATIONS[cfg.activation],
    )
