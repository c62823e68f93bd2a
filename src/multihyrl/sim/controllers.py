"""Controllers of the sample-and-hold loop (App. B.4); the protocol is `multihyrl.types.Controller`.

The normal agent (eq. 32) has no logic; the MultiHyRL supervisor (`hybrid.supervisor`,
eqs. 36-40) keeps (q, lambda). Controllers are pytrees, so `jax.jit` takes them as arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax

from ..learning.policy import Policy


class NoLogic(NamedTuple):
    """The logic state of a memoryless controller: nothing."""


@dataclass(frozen=True)
class PolicyController:
    """A memoryless policy: u = pi(z + m) at every sample (the normal agent, eq. 32)."""

    policy: Policy
    name: str = "normal"

    def init(self, keys, position, heading, layout, setpoint) -> NoLogic:
        return NoLogic()

    def act(self, logic, obs, position, heading, t, layout, setpoint):
        return self.policy.act_batch_last(obs.image_t, obs.vector), logic

    def summary(self, logic) -> dict:
        return {}


jax.tree_util.register_dataclass(PolicyController, data_fields=["policy"], meta_fields=["name"])
