"""torchrl_delay: execution-time delay compensation for pre-trained multi-agent TorchRL policies.

Data flow: env → :mod:`~torchrl_delay.channel` (delay and loss) → belief filter → unchanged policy.
"""

from torchrl_delay import _seeding  # noqa: F401  (env.set_seed seeds the package's transforms)
from torchrl_delay.channel import DelayChannel
from torchrl_delay.layouts import get_layout

__all__ = ["DelayChannel", "get_layout"]
__version__ = "0.1.0"
