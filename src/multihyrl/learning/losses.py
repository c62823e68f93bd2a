"""The PPO objective (App. A, eqs. 17, 20 and 23; SB3's PPO loss), shared by the vehicle's trainer
(`learning.ppo`) and the learned adversary's (`multihyrl.adversary`). `mean` is how a batch is averaged:
`jnp.mean` for the vehicle's full batches, a mean weighted by the live samples for the adversary's episodes."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from .networks import gaussian_entropy

Mean = Callable[[jnp.ndarray], jnp.ndarray]


def clipped_surrogate(ratio, advantage, clip_range: float, mean: Mean = jnp.mean):
    """L^CLIP of eqs. 20 and 23, as a loss to minimise: -mean(min(r A, clip(r, 1-eps, 1+eps) A))."""
    return -mean(jnp.minimum(ratio * advantage, jnp.clip(ratio, 1 - clip_range, 1 + clip_range) * advantage))


def ppo_objective(log_prob, log_std, value, batch, advantage, *, clip_range: float, vf_coef: float, ent_coef: float,
                  mean: Mean = jnp.mean):
    """Clipped surrogate + vf_coef * value MSE (eq. 17) - ent_coef * entropy, with the statistics a training
    curve records. `log_prob` is the new policy's log-density of `batch["action"]`, `advantage` already
    normalised as the trainer wants."""
    log_ratio = log_prob - batch["log_prob"]
    ratio = jnp.exp(log_ratio)
    policy_loss = clipped_surrogate(ratio, advantage, clip_range, mean)
    value_loss = mean((batch["return"] - value) ** 2)
    entropy = gaussian_entropy(log_std)
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    stats = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
             "approx_kl": mean((ratio - 1) - log_ratio),
             "clip_fraction": mean(jnp.abs(ratio - 1) > clip_range)}
    return loss, stats
