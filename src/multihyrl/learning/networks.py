"""The CNN + MLP actor-critic of App. A.2, as pure functions on a flat parameter dict.

Parameter names and layouts are Stable-Baselines3's `MultiInputPolicy` ones (PyTorch:
Conv2D weight (out, in, kh, kw), Dense weight (out, in), y = W x + b), so the authors'
released agents load unchanged and checkpoints stay framework-neutral.

    image (1, 64, 64) -> Conv2D(2, 6x6, stride 2, valid) -> ReLU -> MaxPool 2 -> flatten (C, H, W): 450
    vector [e_p, e_theta] -> Dense 32 -> ReLU: 32
    features = concat(image 450, vector 32) = 482, shared by
    actor:  Dense 32 -> ReLU -> Dense 32 -> ReLU -> Dense 2 (action means); log_std (2,), state independent
    critic: Dense 32 -> ReLU -> Dense 32 -> ReLU -> Dense 1

Speed: on CPU the 2-channel 6x6/stride-2 convolution dominates the PPO update.
It is written as 36 shifted multiply-adds over images stored batch-last, (H, W, B), so every
operation runs along the contiguous batch axis; the whole network runs batch-last inside.
`test_networks.py` checks the layer against `jax.lax.conv_general_dilated`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

Params = dict[str, jax.Array]


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of App. A.2 (the defaults) and the orthogonal-init gains of SB3."""

    n_res: int = 64
    conv_channels: int = 2
    conv_kernel: int = 6
    conv_stride: int = 2
    pool: int = 2
    vector_features: int = 32
    hidden: tuple[int, ...] = (32, 32)
    n_actions: int = 2
    log_std_init: float = 0.0
    gain_hidden: float = math.sqrt(2)
    gain_policy: float = 0.01
    gain_value: float = 1.0

    @property
    def conv_out(self) -> int:
        return (self.n_res - self.conv_kernel) // self.conv_stride + 1

    @property
    def image_features(self) -> int:
        side = self.conv_out // self.pool
        return self.conv_channels * side * side

    @property
    def features(self) -> int:
        return self.image_features + self.vector_features


CONV = "features_extractor.extractors.image.0"
VECTOR = "features_extractor.extractors.vector.0"
ACTOR = "mlp_extractor.policy_net"
CRITIC = "mlp_extractor.value_net"


def param_shapes(cfg: NetworkConfig = NetworkConfig()) -> dict[str, tuple[int, ...]]:
    """Name -> shape of every parameter (the architecture a checkpoint is checked against)."""
    k, c = cfg.conv_kernel, cfg.conv_channels
    shapes = {f"{CONV}.weight": (c, 1, k, k), f"{CONV}.bias": (c,),
              f"{VECTOR}.weight": (cfg.vector_features, 2), f"{VECTOR}.bias": (cfg.vector_features,)}
    for prefix in (ACTOR, CRITIC):
        width = cfg.features
        for i, h in enumerate(cfg.hidden):
            shapes[f"{prefix}.{2 * i}.weight"] = (h, width)
            shapes[f"{prefix}.{2 * i}.bias"] = (h,)
            width = h
    shapes["action_net.weight"] = (cfg.n_actions, cfg.hidden[-1])
    shapes["action_net.bias"] = (cfg.n_actions,)
    shapes["value_net.weight"] = (1, cfg.hidden[-1])
    shapes["value_net.bias"] = (1,)
    shapes["log_std"] = (cfg.n_actions,)
    return shapes


def init_params(key, cfg: NetworkConfig = NetworkConfig()) -> Params:
    """Orthogonal init (gain sqrt 2 hidden and feature layers, 0.01 policy head, 1 value head),
    zero biases, log_std = log_std_init: Stable-Baselines3's `ortho_init`."""
    shapes = param_shapes(cfg)
    params: Params = {}
    keys = dict(zip(shapes, jax.random.split(key, len(shapes))))
    for name, shape in shapes.items():
        if name == "log_std":
            params[name] = jnp.full(shape, cfg.log_std_init, jnp.float32)
        elif name.endswith(".bias"):
            params[name] = jnp.zeros(shape, jnp.float32)
        else:
            gain = cfg.gain_policy if name.startswith("action_net") else (
                cfg.gain_value if name.startswith("value_net") else cfg.gain_hidden)
            flat = (shape[0], math.prod(shape[1:]))  # PyTorch's orthogonal_: rows x (fan-in)
            params[name] = (jax.nn.initializers.orthogonal(gain)(keys[name], flat, jnp.float32)).reshape(shape)
    return params


def conv2d_batch_last(image, weight, bias, stride: int):
    """Valid 2-D convolution (cross-correlation, PyTorch semantics) of (H, W, B) images.

    weight (C, 1, k, k), bias (C,) -> (C, H', W', B) with H' = (H - k) // stride + 1.
    Written as k*k shifted multiply-adds along the contiguous batch axis.
    """
    channels, _, k, _ = weight.shape
    out = (image.shape[0] - k) // stride + 1
    span = stride * (out - 1) + 1
    acc = None
    for kh in range(k):
        for kw in range(k):
            window = image[kh:kh + span:stride, kw:kw + span:stride, :]
            term = weight[:, 0, kh, kw][:, None, None, None] * window[None]
            acc = term if acc is None else acc + term
    return acc + bias[:, None, None, None]


def max_pool_batch_last(x, size: int):
    """Non-overlapping max pooling (PyTorch MaxPool2d(size)) of (C, H, W, B); floor on odd sizes."""
    c, h, w, b = x.shape
    h2, w2 = h // size, w // size
    x = x[:, :h2 * size, :w2 * size]
    return x.reshape(c, h2, size, w2, size, b).max(axis=(2, 4))


def _dense(params: Params, name: str, x):
    """y = W x + b on batch-last (features, B) activations."""
    return params[f"{name}.weight"] @ x + params[f"{name}.bias"][:, None]


def _mlp(params: Params, prefix: str, x, depth: int):
    for i in range(depth):
        x = jax.nn.relu(_dense(params, f"{prefix}.{2 * i}", x))
    return x


def features_batch_last(params: Params, image_t, vector, cfg: NetworkConfig = NetworkConfig()):
    """Shared feature extractor: image (H, W, B) floats 0/1 and vector (B, 2) -> (482, B)."""
    conv = conv2d_batch_last(image_t, params[f"{CONV}.weight"], params[f"{CONV}.bias"], cfg.conv_stride)
    pooled = max_pool_batch_last(jax.nn.relu(conv), cfg.pool)
    image_features = pooled.reshape(-1, pooled.shape[-1])  # (C, H, W) flatten order
    vector_features = jax.nn.relu(_dense(params, VECTOR, vector.T))
    return jnp.concatenate([image_features, vector_features], axis=0)


def actor_critic_batch_last(params: Params, image_t, vector, cfg: NetworkConfig = NetworkConfig()):
    """(action means (B, 2), log_std (2,), value (B,)) from batch-last images (H, W, B)."""
    feats = features_batch_last(params, image_t, vector, cfg)
    depth = len(cfg.hidden)
    mean = _dense(params, "action_net", _mlp(params, ACTOR, feats, depth)).T
    value = _dense(params, "value_net", _mlp(params, CRITIC, feats, depth))[0]
    return mean, params["log_std"], value


def to_batch_last(image):
    """(B, H, W) uint8/float images -> (H, W, B) float32 0.0/1.0 (no scaling, docs/METHOD.md §2)."""
    return jnp.moveaxis(jnp.asarray(image), 0, -1).astype(jnp.float32)


def actor_critic(params: Params, image, vector, cfg: NetworkConfig = NetworkConfig()):
    """The network on batch-first observations: image (B, H, W) [or (B, 1, H, W)], vector (B, 2)."""
    image = jnp.asarray(image)
    if image.ndim == 4:
        image = image[:, 0]
    return actor_critic_batch_last(params, to_batch_last(image), jnp.asarray(vector, jnp.float32), cfg)


def gaussian_log_prob(mean, log_std, action):
    """log N(action; mean, diag(exp(log_std))^2), summed over action dimensions."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def gaussian_entropy(log_std):
    """Entropy of the diagonal Gaussian: sum(0.5 + 0.5 log(2 pi) + log_std)."""
    return jnp.sum(0.5 + 0.5 * math.log(2 * math.pi) + log_std, axis=-1)
