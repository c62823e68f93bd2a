"""The functional env: start distribution, termination reasons, auto-reset, determinism."""

import jax
import jax.numpy as jnp
import numpy as np

from multihyrl import layouts
from multihyrl.config import EVAL, PAPER
from multihyrl.env import EnvParams, EnvState, StepEnd, batch_step_autoreset, reset, sample_start, step, step_autoreset

CANON = EnvParams.of(layouts.load("canonical"))


def test_start_distribution_satisfies_design():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    p, th = jax.vmap(sample_start, in_axes=(0, None))(keys, CANON)
    p, th = np.asarray(p), np.asarray(th)
    d_goal = np.linalg.norm(p, axis=1)
    assert np.all(d_goal > 1.0) and np.all(d_goal < 6.0)
    assert np.all(np.linalg.norm(p - np.array([-2.0, 0.0]), axis=1) > 0.55)
    assert np.all(np.abs(p) < 9.0)
    off = (th - np.arctan2(-p[:, 1], -p[:, 0]) + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(off) <= np.pi / 2 + 1e-5)
    assert abs(off.mean()) < 0.05 and off.std() > 0.8  # U(-pi/2, pi/2): std = 0.907
    # uniform in area: the fraction within radius 3 is (9 - 1) / (36 - 1), minus the obstacle disc
    frac = np.mean(d_goal < 3.0)
    expected = (np.pi * (9 - 1) - np.pi * 0.55**2) / (np.pi * (36 - 1) - np.pi * 0.55**2)
    assert abs(frac - expected) < 0.025


def test_reset_is_deterministic():
    a, oa = reset(jax.random.PRNGKey(3), CANON)
    b, ob = reset(jax.random.PRNGKey(3), CANON)
    np.testing.assert_array_equal(np.asarray(a.position), np.asarray(b.position))
    np.testing.assert_array_equal(np.asarray(oa.image), np.asarray(ob.image))


def _state(x, y, theta, k=0):
    return EnvState(jnp.array([x, y], jnp.float32), jnp.float32(theta), jnp.int32(k))


def test_reaching_terminates():
    s, _, r, term, trunc, info = step(_state(0.1, 0.0, np.pi), jnp.array([1.0, 0.0]), CANON)
    assert bool(term) and not bool(trunc) and int(info["outcome"]) == StepEnd.REACHED


def test_training_mode_does_not_stop_on_collision():
    s = _state(-2.55, 0.0, 0.0)  # driving into the obstacle at (-2, 0)
    s, _, r, term, trunc, info = step(s, jnp.array([1.0, 0.0]), CANON, PAPER)
    assert bool(info["collision"]) and not bool(term) and int(info["outcome"]) == StepEnd.RUNNING
    s, _, r, term, trunc, info = step(_state(-2.55, 0.0, 0.0), jnp.array([1.0, 0.0]), CANON, EVAL)
    assert bool(term) and int(info["outcome"]) == StepEnd.COLLISION


def test_out_of_bounds_in_eval_mode():
    _, _, _, term, _, info = step(_state(9.99, 5.0, 0.0), jnp.array([1.0, 0.0]), CANON, EVAL)
    assert bool(term) and int(info["outcome"]) == StepEnd.OUT_OF_BOUNDS
    _, _, _, term, _, info = step(_state(9.99, 5.0, 0.0), jnp.array([1.0, 0.0]), CANON, PAPER)
    assert not bool(term) and bool(info["out_of_bounds"])


def test_horizon_truncates():
    s = _state(4.0, 4.0, 0.0, k=PAPER.horizon - 1)
    _, _, _, term, trunc, info = step(s, jnp.array([0.0, 0.0]), CANON)
    assert bool(trunc) and not bool(term) and int(info["outcome"]) == StepEnd.HORIZON


def test_batched_autoreset_matches_vmap():
    n = 64
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    state, _ = jax.vmap(reset, in_axes=(0, None))(keys, CANON)
    state = EnvState(state.position, state.heading, jnp.arange(n, dtype=jnp.int32) + 150)  # some hit the horizon
    action = jax.random.uniform(jax.random.PRNGKey(2), (n, 2), minval=-1, maxval=1)
    rkeys = jax.random.split(jax.random.PRNGKey(4), n)
    a = batch_step_autoreset(rkeys, state, action, CANON)
    b = jax.vmap(step_autoreset, in_axes=(0, 0, 0, None))(rkeys, state, action, CANON)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    done = np.asarray(a[3])
    assert done.sum() > 0 and np.all(np.asarray(a[0].step)[done] == 0)
