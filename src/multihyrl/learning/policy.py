"""`Policy`: the deterministic policy pi = mu (App. A.1) of a trained agent, jittable."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp

from ..config import config_from_dict
from .checkpoint import load_agent
from .networks import NetworkConfig, Params, actor_critic, actor_critic_batch_last


@dataclass(frozen=True)
class Policy:
    """Maps batched observations (image (B, 64, 64) or (B, 1, 64, 64), vector (B, 2)) to
    deterministic actions, the Gaussian mean clipped to [-1, 1]. A pytree: pass it to jit."""

    params: Params
    network: NetworkConfig = field(default_factory=NetworkConfig)
    name: str = "policy"

    def __call__(self, image, vector):
        mean, _, _ = actor_critic(self.params, image, vector, self.network)
        return jnp.clip(mean, -1.0, 1.0)

    def act_batch_last(self, image_t, vector):
        """Same, for images already batch-last (H, W, B) float32."""
        mean, _, _ = actor_critic_batch_last(self.params, image_t, vector, self.network)
        return jnp.clip(mean, -1.0, 1.0)

    def value(self, image, vector):
        return actor_critic(self.params, image, vector, self.network)[2]

    @classmethod
    def load(cls, path: str | Path) -> "Policy":
        params, info = load_agent(path)
        network = config_from_dict(NetworkConfig, info.get("network", {}))
        return cls(params=params, network=network, name=info.get("name", Path(path).stem))


jax.tree_util.register_dataclass(Policy, data_fields=["params"], meta_fields=["network", "name"])
