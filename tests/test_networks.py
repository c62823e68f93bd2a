"""App. A.2 network: the fast convolution against lax.conv, shapes, init, the Gaussian."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl.learning import NetworkConfig, actor_critic, init_params, param_shapes
from multihyrl.learning.networks import conv2d_batch_last, gaussian_entropy, gaussian_log_prob, max_pool_batch_last


def test_conv_matches_reference_convolution():
    key = jax.random.PRNGKey(0)
    x = (jax.random.uniform(key, (5, 64, 64)) < 0.3).astype(jnp.float32)
    w = jax.random.normal(jax.random.PRNGKey(1), (2, 1, 6, 6))
    b = jnp.array([0.1, -0.2])
    ref = jax.lax.conv_general_dilated(x[:, None], w, (2, 2), "VALID",
                                       dimension_numbers=("NCHW", "OIHW", "NCHW")) + b[None, :, None, None]
    ours = conv2d_batch_last(jnp.moveaxis(x, 0, -1), w, b, 2)
    np.testing.assert_allclose(np.moveaxis(np.asarray(ours), -1, 0), np.asarray(ref), atol=1e-5)
    assert ours.shape == (2, 30, 30, 5)


@pytest.mark.parametrize("stride", [1, 2])
def test_conv_gradient_matches_reference_convolution(stride):
    """Gradients through the shifted multiply-adds equal those of the reference convolution."""
    x = (jax.random.uniform(jax.random.PRNGKey(0), (5, 64, 64)) < 0.3).astype(jnp.float32)
    w = jax.random.normal(jax.random.PRNGKey(1), (2, 1, 6, 6))
    b = jnp.array([0.1, -0.2])
    n = (64 - 6) // stride + 1
    probe = jax.random.normal(jax.random.PRNGKey(2), (5, 2, n, n))

    def ref_loss(w, b):
        y = jax.lax.conv_general_dilated(x[:, None], w, (stride, stride), "VALID",
                                         dimension_numbers=("NCHW", "OIHW", "NCHW")) + b[None, :, None, None]
        return jnp.sum(jnp.tanh(y) * probe)

    def our_loss(w, b):
        y = conv2d_batch_last(jnp.moveaxis(x, 0, -1), w, b, stride)
        return jnp.sum(jnp.tanh(jnp.moveaxis(y, -1, 0)) * probe)

    ref, ours = jax.grad(ref_loss, argnums=(0, 1))(w, b), jax.jit(jax.grad(our_loss, argnums=(0, 1)))(w, b)
    for r, o in zip(ref, ours):
        np.testing.assert_allclose(np.asarray(o), np.asarray(r), rtol=1e-4, atol=1e-3)


def test_max_pool_matches_numpy():
    x = np.random.default_rng(0).normal(size=(2, 30, 30, 3)).astype(np.float32)
    ref = x.reshape(2, 15, 2, 15, 2, 3).max(axis=(2, 4))
    np.testing.assert_array_equal(np.asarray(max_pool_batch_last(jnp.asarray(x), 2)), ref)


def test_architecture_shapes_and_init():
    cfg = NetworkConfig()
    assert cfg.image_features == 450 and cfg.features == 482
    shapes = param_shapes(cfg)
    assert shapes["features_extractor.extractors.image.0.weight"] == (2, 1, 6, 6)
    assert shapes["mlp_extractor.policy_net.0.weight"] == (32, 482)
    params = init_params(jax.random.PRNGKey(0))
    w = np.asarray(params["mlp_extractor.policy_net.2.weight"])
    np.testing.assert_allclose(w @ w.T, 2.0 * np.eye(32), atol=1e-4)  # orthogonal, gain sqrt(2)
    a = np.asarray(params["action_net.weight"])
    np.testing.assert_allclose(a @ a.T, 1e-4 * np.eye(2), atol=1e-7)  # gain 0.01
    assert np.all(np.asarray(params["log_std"]) == 0)
    mean, log_std, value = actor_critic(params, jnp.zeros((4, 1, 64, 64)), jnp.ones((4, 2)))
    assert mean.shape == (4, 2) and log_std.shape == (2,) and value.shape == (4,)


def test_matches_a_numpy_forward_pass():
    """Written from the App. A.2 description in NumPy (PyTorch layouts), independent of ours."""
    params = {k: np.asarray(v) for k, v in init_params(jax.random.PRNGKey(3)).items()}
    params = {k: v + 0.05 * np.random.default_rng(1).normal(size=v.shape).astype(np.float32) for k, v in params.items()}
    rng = np.random.default_rng(2)
    image = (rng.uniform(size=(3, 64, 64)) < 0.2).astype(np.float32)
    vector = rng.normal(size=(3, 2)).astype(np.float32)

    def forward(img, vec):
        w = params["features_extractor.extractors.image.0.weight"]
        b = params["features_extractor.extractors.image.0.bias"]
        conv = np.zeros((2, 30, 30), np.float32)
        for c in range(2):
            for i in range(30):
                for j in range(30):
                    conv[c, i, j] = np.sum(w[c, 0] * img[2 * i:2 * i + 6, 2 * j:2 * j + 6]) + b[c]
        pooled = np.maximum(conv, 0).reshape(2, 15, 2, 15, 2).max(axis=(2, 4)).reshape(-1)
        v = np.maximum(params["features_extractor.extractors.vector.0.weight"] @ vec
                       + params["features_extractor.extractors.vector.0.bias"], 0)
        f = np.concatenate([pooled, v])
        h = f
        for i in (0, 2):
            layer = f"mlp_extractor.policy_net.{i}"
            h = np.maximum(params[f"{layer}.weight"] @ h + params[f"{layer}.bias"], 0)
        return params["action_net.weight"] @ h + params["action_net.bias"]

    mean, _, _ = actor_critic({k: jnp.asarray(v) for k, v in params.items()}, image, vector)
    for k in range(3):
        np.testing.assert_allclose(np.asarray(mean[k]), forward(image[k], vector[k]), atol=1e-4)


def test_gaussian_log_prob_and_entropy():
    mean, log_std = jnp.array([[0.5, -1.0]]), jnp.array([0.2, -0.3])
    action = jnp.array([[1.0, 0.0]])
    std = np.exp([0.2, -0.3])
    expected = sum(-0.5 * ((a - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
                   for a, m, s in zip([1.0, 0.0], [0.5, -1.0], std))
    assert float(gaussian_log_prob(mean, log_std, action)[0]) == pytest.approx(expected, rel=1e-6)
    assert float(gaussian_entropy(log_std)) == pytest.approx(
        sum(0.5 * math.log(2 * math.pi * math.e * s**2) for s in std), rel=1e-6)
