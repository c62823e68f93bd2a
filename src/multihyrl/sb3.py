"""Stable-Baselines3 interop: train the paper's network with SB3 and bring SB3 models in as agents.

Needs the optional `sb3` extra (`pip install -e ".[sb3]"`: Stable-Baselines3 and PyTorch).

    import gymnasium as gym
    import multihyrl.sb3
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("MultiHyRL/BirdsEyeView-v0", n_envs=8)
    model = PPO("MultiInputPolicy", env, policy_kwargs=multihyrl.sb3.paper_policy_kwargs(),
                **multihyrl.sb3.paper_ppo_kwargs())
    model.learn(5_000_000)
    model.save("normal.zip")     # then: multihyrl import sb3 normal.zip --out agents/normal

`paper_policy_kwargs` is App. A.2's network (`PaperFeaturesExtractor`: Conv2D 2x6x6 stride 2,
ReLU, MaxPool 2 on the image; Dense 32, ReLU on [e_p, e_theta]; then 32-32 ReLU heads) and
`paper_ppo_kwargs` Table 1's PPO settings (`learning.ppo.PPOConfig`, docs/METHOD.md §5). The
Gymnasium env emits its image as uint8 0/255 (`env.gym_adapter`), SB3's image convention, so SB3
divides it by 255 and the network sees the 0/1 image the project's own trainer feeds it.

`import_model` turns a saved SB3 model of this architecture into a project agent (`agent.npz`
and its sidecar): SB3's `MultiInputPolicy` parameter names are the project's own
(`learning.networks`), so the state dict is taken over as it is. Any other architecture is
refused with a `SB3ImportError` that says what differs.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .errors import MultiHyRLError
from .learning.checkpoint import check_architecture, save_agent
from .learning.networks import NetworkConfig
from .learning.ppo import PPOConfig

try:
    import stable_baselines3
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(f"multihyrl.sb3 needs the optional 'sb3' extra (pip install -e \".[sb3]\"): {exc}") from exc


class SB3ImportError(MultiHyRLError):
    """An SB3 model that is not the paper's architecture, or a file that is not an SB3 model."""


OBSERVATION_KEYS = ("image", "vector")
"""The order in which the features are concatenated: image features first (App. A.2, eq. 26).
Gymnasium's `Dict` space sorts its keys, which gives the same order."""


class PaperFeaturesExtractor(BaseFeaturesExtractor):
    """App. A.2's shared feature extractor: image (1, n, n) in [0, 1] -> Conv2D(C, k x k, stride s,
    valid) -> ReLU -> MaxPool -> flatten (C, H, W); vector (2,) -> Dense -> ReLU; concatenated.

    The module names (`extractors.image.0`, `extractors.vector.0`) are those of SB3's
    `CombinedExtractor`, so the state dict has `learning.networks`' parameter names."""

    def __init__(self, observation_space: spaces.Dict, network: NetworkConfig | None = None):
        network = network or NetworkConfig()
        super().__init__(observation_space, features_dim=network.features)
        self.extractors = nn.ModuleDict({
            "image": nn.Sequential(nn.Conv2d(1, network.conv_channels, network.conv_kernel, stride=network.conv_stride),
                                   nn.ReLU(), nn.MaxPool2d(network.pool), nn.Flatten()),
            "vector": nn.Sequential(nn.Linear(2, network.vector_features), nn.ReLU()),
        })

    def forward(self, observations: dict) -> torch.Tensor:
        return torch.cat([self.extractors[key](observations[key]) for key in OBSERVATION_KEYS], dim=1)


def paper_policy_kwargs(network: NetworkConfig = NetworkConfig()) -> dict:
    """`policy_kwargs` for `PPO("MultiInputPolicy", ...)` that build App. A.2's actor-critic: the
    shared `PaperFeaturesExtractor`, two ReLU layers per head, a state-independent log-std at
    `log_std_init` and SB3's orthogonal init (the gains of `NetworkConfig`)."""
    hidden = list(network.hidden)
    return {"features_extractor_class": PaperFeaturesExtractor,
            "features_extractor_kwargs": {"network": network},
            "share_features_extractor": True,
            "net_arch": {"pi": hidden, "vf": hidden},
            "activation_fn": nn.ReLU,
            "log_std_init": network.log_std_init,
            "ortho_init": True,
            "normalize_images": True}


def paper_ppo_kwargs(config: PPOConfig = PPOConfig()) -> dict:
    """Keyword arguments of SB3's `PPO` for Table 1's settings (`PPOConfig`; docs/METHOD.md §5).
    The number of environments is the VecEnv's: make it with `config.n_envs` (8). Adam's epsilon
    (1e-5) is SB3's default for PPO."""
    return {"learning_rate": config.learning_rate, "n_steps": config.n_steps, "batch_size": config.minibatch_size,
            "n_epochs": config.n_epochs, "gamma": config.gamma, "gae_lambda": config.gae_lambda,
            "clip_range": config.clip_range, "ent_coef": config.ent_coef, "vf_coef": config.vf_coef,
            "max_grad_norm": config.max_grad_norm, "normalize_advantage": config.normalize_advantage}


def _refuse(path, reason: str):
    raise SB3ImportError(f"'{path}' is not an SB3 model of the paper's network (App. A.2): {reason}; "
                         "train it with multihyrl.sb3.paper_policy_kwargs()")


def check_paper_model(path, data: dict, state: dict) -> NetworkConfig:
    """The `NetworkConfig` of an SB3 model's saved `data` and policy `state`, or `SB3ImportError`
    naming what is not App. A.2's network: the policy class, the extractor, the activation, the
    image scaling, the spaces or the parameter shapes."""
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, ActorCriticPolicy)):
        _refuse(path, f"its policy is {getattr(policy_class, '__name__', policy_class)!r}, not an actor-critic "
                      "(MultiInputPolicy)")
    kwargs = data.get("policy_kwargs") or {}
    extractor = kwargs.get("features_extractor_class")
    if extractor is not PaperFeaturesExtractor:
        _refuse(path, f"its features extractor is {getattr(extractor, '__name__', extractor) or 'SB3 default'}, "
                      "not PaperFeaturesExtractor")
    network = (kwargs.get("features_extractor_kwargs") or {}).get("network") or NetworkConfig()
    checks = {"activation_fn": (kwargs.get("activation_fn"), nn.ReLU),
              "share_features_extractor": (kwargs.get("share_features_extractor", True), True),
              "normalize_images": (kwargs.get("normalize_images", True), True),
              "squash_output": (kwargs.get("squash_output", False), False),
              "use_sde": (kwargs.get("use_sde", data.get("use_sde", False)), False)}
    for name, (value, wanted) in checks.items():
        if value is not wanted and value != wanted:
            shown, expected = (getattr(v, "__name__", v) for v in (value, wanted))
            _refuse(path, f"{name} is {shown!r}, expected {expected!r}")
    obs_space, act_space = data.get("observation_space"), data.get("action_space")
    if not (isinstance(obs_space, spaces.Dict) and tuple(obs_space.spaces) == OBSERVATION_KEYS):
        _refuse(path, f"its observation space is {obs_space}, expected Dict(image, vector)")
    if not (isinstance(act_space, spaces.Box) and act_space.shape == (network.n_actions,)):
        _refuse(path, f"its action space is {act_space}, expected Box(-1, 1, ({network.n_actions},))")
    try:
        check_architecture(state, network, str(path))
    except MultiHyRLError as exc:
        _refuse(path, str(exc).split(": ", 1)[-1])
    return network


ALIASES = ("pi_features_extractor.", "vf_features_extractor.")
"""SB3 (2.x) lists a shared extractor's parameters three times: as `features_extractor.*` and
under these two aliases of the same module."""


def without_aliases(path, state: dict) -> dict:
    """The state dict with the aliases of the shared extractor dropped, once checked to be the same arrays."""
    kept = {k: v for k, v in state.items() if not k.startswith(ALIASES)}
    for key in set(state) - set(kept):
        shared = "features_extractor." + key.split(".", 1)[1]
        if shared not in kept or not np.array_equal(state[key], kept[shared]):
            _refuse(path, f"'{key}' is not an alias of the shared '{shared}' (separate extractors per head)")
    return kept


def read_model(path: str | Path) -> tuple[dict, dict]:
    """(data, policy state dict as NumPy float32 arrays) of an SB3 `.zip`, read without building the model."""
    path = Path(path)
    if not path.is_file():
        raise SB3ImportError(f"'{path}': no such file")
    try:
        data, params, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
    except Exception as exc:  # SB3 raises many kinds (zipfile, pickle, torch) on a file that is not its own
        raise SB3ImportError(f"'{path}' is not a readable SB3 model ({type(exc).__name__}: {exc})") from None
    if not data or not params or "policy" not in params:
        raise SB3ImportError(f"'{path}' holds no SB3 policy parameters")
    state = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in params["policy"].items()}
    return data, without_aliases(path, state)


def random_observations(n: int, layout: str = "paper-8", seed: int = 0) -> dict[str, np.ndarray]:
    """`n` Gymnasium observations (batched "image" (n, 1, 64, 64) 0/255, "vector" (n, 2)) along random
    walks on `layout`, the env reset whenever an episode ends: obstacles are in view in some of them."""
    import gymnasium as gym

    from .env.gym_adapter import ENV_ID

    env = gym.make(ENV_ID, layout=layout)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    images, vectors = [], []
    for _ in range(n):
        images.append(obs["image"])
        vectors.append(obs["vector"])
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if terminated or truncated:
            obs, _ = env.reset()
    return {"image": np.stack(images), "vector": np.stack(vectors)}


def action_difference(model, agent: str | Path, observations: dict[str, np.ndarray]) -> float:
    """The largest |a_SB3 - a_agent| over `observations` and both action components: SB3's
    `model.predict(deterministic=True)` against the project's `Policy` of the imported `agent`
    (which takes the 0/1 image: the Gymnasium image divided by `IMAGE_SCALE`)."""
    from .env.gym_adapter import IMAGE_SCALE
    from .learning.policy import Policy

    expected, _ = model.predict(observations, deterministic=True)
    actions = Policy.load(agent)(observations["image"][:, 0] / IMAGE_SCALE, observations["vector"])
    return float(np.abs(np.asarray(actions) - expected).max())


def import_model(path: str | Path, out: str | Path, name: str | None = None) -> Path:
    """Write the SB3 model at `path` as a project agent `out/agent.npz` (+ sidecar recording its
    source, hash, SB3 / PyTorch versions and training steps); returns the .npz path."""
    path = Path(path)
    data, state = read_model(path)
    network = check_paper_model(path, data, state)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    provenance = {"source": str(path), "source_sha256": digest, "stable_baselines3": stable_baselines3.__version__,
                  "torch": torch.__version__, "num_timesteps": int(data.get("num_timesteps", 0)),
                  "algorithm_seed": data.get("seed")}
    target = Path(out) / "agent.npz"
    return save_agent(target, state, network, name=name or path.stem, imported_from="stable-baselines3",
                      sb3=provenance, command=f"multihyrl import sb3 {path} --out {out}")
