"""Controllers of the sample-and-hold loop (App. B.4).

A controller has its own logic state, reset per episode by `init(keys, positions, headings,
layout, setpoint)` and updated at every sample by `act(logic, obs, positions, headings, t,
layout, setpoint) -> (actions, logic)`, where `obs`, `positions` and `headings` are the
*perceived* ones (`obs` a `simulate.Perceived`). Both work on a leading batch axis of episodes. The normal agent (eq. 32) has no logic; the MultiHyRL supervisor (eq. 37)
keeps (q, lambda). Controllers are pytrees, so `jax.jit` takes them as arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax

from ..learning.policy import Policy


@dataclass(frozen=True)
class PolicyController:
    """A memoryless policy: u = pi(z + m) at every sample (the normal agent, eq. 32)."""

    policy: Policy
    name: str = "normal"

    def init(self, key, position, heading, layout, setpoint):
        return {}

    def act(self, logic, obs, position, heading, t, layout, setpoint):
        return self.policy.act_batch_last(obs.image_t, obs.vector), logic


jax.tree_util.register_dataclass(PolicyController, data_fields=["policy"], meta_fields=["name"])
