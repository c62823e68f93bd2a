"""Learning (App. A): the CNN + MLP actor-critic, PPO, checkpoints, the deterministic policy."""

from .checkpoint import load_agent, load_run, params_hash, save_agent, save_run
from .networks import NetworkConfig, actor_critic, init_params, param_shapes
from .policy import Policy
from .ppo import PRESETS, PPOConfig, Runner, Task, Transition, gae, make_train, ppo_loss

__all__ = ["load_agent", "load_run", "params_hash", "save_agent", "save_run", "NetworkConfig", "actor_critic",
           "init_params", "param_shapes", "Policy", "PRESETS", "PPOConfig", "Runner", "Task", "Transition", "gae",
           "make_train", "ppo_loss"]
