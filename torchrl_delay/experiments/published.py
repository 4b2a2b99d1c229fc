"""A peer method's published figures, printed beside this project's measurements: RDC on MPE.

RDC (*Rainbow Delay Compensation*, NeurIPS 2025) reports, on MPE Spread and Tag, the mean return of
QMIX trained without delay and tested with it ("Oracle": the role of this project's ``stale``) and of
its best compensator (Echo + DR + H + KD, history window ``k = 9``), 1280 test episodes per setting,
at fixed delays and at its own random delays (this project's ``rdc:lo:hi`` settings). Its return is
the shared team reward *summed* over the agents; this project's is the *mean* over the agents, so
RDC's scale is ``n_agents ×`` ours (:attr:`PublishedReference.return_scale`, 3 on both tasks).

The runner's tables (:func:`~torchrl_delay.experiments.runner.run_experiment`) show every return on
the reference's scale beside ours and the reference's figures beside each setting it publishes,
whenever :func:`published_reference` finds one for the config: by its ``task``, or, for your own env
(``task`` a label or null), by its ``layout`` when that is a registered name (e.g. Tag with another
prey is compared with Tag's figures).

*Decision*: RDC's ρ is computed from its published returns with this project's formula,
``(R_best − R_oracle) / (R_undelayed − R_oracle)``, RDC's delay-free return as the ceiling, because
RDC publishes returns, not recovery ratios; a setting it does not publish reads NaN (shown "–"),
never an interpolation.

Example:
    >>> ref = published_reference({"task": "mpe/simple_tag_v3"})
    >>> ref.label, ref.return_scale
    ('RDC', 3.0)
    >>> round(ref.recovery("fixed:6"), 2), round(ref.recovery("rdc:3:9"), 2)
    (0.76, 0.8)
    >>> ref.recovery("fixed:5")
    nan
    >>> published_reference({"task": None, "layout": "mpe/simple_spread_v3"}).undelayed
    -33.1
    >>> published_reference({"task": "vmas/balance"}) is None
    True
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ["PUBLISHED", "PublishedReference", "published_reference"]


@dataclass(frozen=True)
class PublishedReference:
    """A peer's published returns on one task, on the peer's own return scale.

    Args:
        label: the peer's name in the tables.
        best_method: the peer's method whose returns ``best`` holds.
        return_scale: the peer's return = ``return_scale`` × this project's return.
        undelayed: the peer's delay-free return.
        stale: its delay-unaware return per setting name (``"fixed:6"``, ``"rdc:3:9"``).
        best: its best method's return per setting name.
    """

    label: str
    best_method: str
    return_scale: float
    undelayed: float
    stale: Mapping[str, float] = field(default_factory=dict)
    best: Mapping[str, float] = field(default_factory=dict)

    def recovery(self, setting: str) -> float:
        """The peer's ρ at ``setting`` from its published returns; NaN where it publishes none."""
        if setting not in self.stale or setting not in self.best:
            return math.nan
        stale = self.stale[setting]
        return (self.best[setting] - stale) / (self.undelayed - stale)


#: RDC's published MPE returns (FT-QMIX, RDC's scale), per registered task.
PUBLISHED: dict[str, PublishedReference] = {
    "mpe/simple_tag_v3": PublishedReference(
        label="RDC",
        best_method="Echo+DR+H+KD",
        return_scale=3.0,
        undelayed=213.4,
        stale={"fixed:6": 84.5, "fixed:12": 66.1, "rdc:3:9": 92.3, "rdc:6:12": 74.8},
        best={"fixed:6": 182.9, "fixed:12": 160.5, "rdc:3:9": 189.2, "rdc:6:12": 178.3},
    ),
    "mpe/simple_spread_v3": PublishedReference(
        label="RDC",
        best_method="Echo+DR+H+KD",
        return_scale=3.0,
        undelayed=-33.1,
        stale={"fixed:6": -48.8, "fixed:12": -67.2, "rdc:3:9": -45.9, "rdc:6:12": -56.4},
        best={"fixed:6": -32.3, "fixed:12": -33.2, "rdc:3:9": -31.4, "rdc:6:12": -32.5},
    ),
}


def published_reference(config: Mapping) -> PublishedReference | None:
    """The published reference of an experiment config (a mapping with ``task`` and optionally
    ``layout``): the task's, else the layout's when it names a registered task; ``None`` if
    neither has one."""
    for key in ("task", "layout"):
        name = config.get(key)
        if isinstance(name, str) and name in PUBLISHED:
            return PUBLISHED[name]
    return None
