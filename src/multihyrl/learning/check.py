"""`multihyrl check normal`: the trained agent in its own canonical setting, no noise (Sec. 3.2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import env as E
from .. import layouts
from ..config import PAPER, EnvConfig
from .policy import Policy


def canonical_check(policy: Policy, episodes: int = 300, seed: int = 0, layout: str = "canonical",
                    config: EnvConfig = PAPER) -> dict:
    """Deterministic policy from the training start distribution for one horizon (10 s).

    Returns the fraction of episodes that reach p* (|p - p*| <= 0.1 at a step) and the
    fraction whose true position is inside an obstacle at any step before reaching.
    """
    params = E.EnvParams.of(layouts.load(layout))

    def episode(key):
        state = E.initial_state(key, params, config)

        def body(carry, _):
            state, reached, touched = carry
            obs = E.get_obs(state, params, config)
            action = policy(obs.image[None], obs.vector[None])[0]
            nxt, _, _, _, info = E.transition(state, action, params, config)
            alive = ~reached
            return (nxt, reached | info["reached"], touched | (alive & info["collision"])), None

        (_, reached, touched), _ = jax.lax.scan(body, (state, jnp.bool_(False), jnp.bool_(False)), None,
                                                length=config.horizon)
        return reached, touched

    reached, touched = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(seed), episodes))
    reached, touched = np.asarray(reached), np.asarray(touched)
    return {"layout": layout, "episodes": episodes, "seed": seed, "reached": float(reached.mean()),
            "touched_obstacle": float(touched.mean())}
