"""The learned adversaries (SA-RL, PA-AD): the action bound, the reward, the observation, PA-AD's actor, and
tiny runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import adversary, layouts
from multihyrl.adversary import AdversaryConfig, LearnedAttack, perturbation_of, sample_reward
from multihyrl.agents import make_controller
from multihyrl.errors import MultiHyRLError
from multihyrl.sim import SimConfig, evaluate
from multihyrl.sim.simulate import Motion
from multihyrl.types import EpisodeOutcome


def test_the_perturbation_stays_in_the_box_for_any_action():
    a = jnp.concatenate([jax.random.normal(jax.random.PRNGKey(0), (1000, 3)) * 50,
                         jnp.array([[1e9, -1e9, 1e9], [0.0, 0.0, 0.0]])])
    m = jax.vmap(lambda x: perturbation_of(x, 0.2, 0.1))(a)
    # the budget in float32, as every attack applies it
    assert jnp.abs(m[:, :2]).max() <= jnp.float32(0.2) and jnp.abs(m[:, 2]).max() <= jnp.float32(0.1)
    assert float(jnp.abs(m[:, :2]).max()) > 0.199  # the corners are reachable
    np.testing.assert_array_equal(np.asarray(m[-1]), [0, 0, 0])


def _motion(position, done=False, outcome=EpisodeOutcome.RUNNING):
    n = len(position)
    return Motion(position=jnp.asarray(position, jnp.float32), heading=jnp.zeros(n), done=jnp.full(n, done),
                  outcome=jnp.full(n, outcome, jnp.int32), end_time=jnp.zeros(n), path_length=jnp.zeros(n),
                  min_clearance=jnp.zeros(n), hit_obstacle=jnp.full(n, -1), arrival_time=jnp.zeros((n, 1)),
                  window_distance=jnp.zeros((n, 1)))


def test_the_reward_is_the_victims_cost_plus_the_failure_bonuses():
    from multihyrl.env import reward

    cfg = AdversaryConfig()
    layout = layouts.load("paper-4")
    sp = jnp.asarray(layout.setpoint)
    before = _motion([[-5.0, 1.0]])
    after = _motion([[-4.9, 1.0]])
    r, done, live = sample_reward(cfg, layout, sp, before, after, 3)
    victim = float(reward(layout, sp, after.position, after.heading, 4 * 0.05)[0])
    assert float(r[0]) == pytest.approx(-victim) and float(r[0]) > 0 and not bool(done[0]) and bool(live[0])
    hit = _motion([[-4.9, 1.0]], done=True, outcome=EpisodeOutcome.COLLISION)
    assert float(sample_reward(cfg, layout, sp, before, hit, 3)[0][0]) == pytest.approx(-victim + cfg.failure_bonus)
    reached = _motion([[-0.05, 0.0]], done=True, outcome=EpisodeOutcome.REACHED)
    r_reach, done, _ = sample_reward(cfg, layout, sp, before, reached, 3)
    assert bool(done[0]) and float(r_reach[0]) < 0.01  # no bonus: reaching p* only ends the income
    stuck, _, _ = sample_reward(cfg, layout, sp, before, after, cfg.horizon - 1)
    assert float(stuck[0]) == pytest.approx(-victim + cfg.stuck_bonus)
    ended = _motion([[-4.9, 1.0]], done=True, outcome=EpisodeOutcome.COLLISION)
    r_after, _, live = sample_reward(cfg, layout, sp, ended, ended, 5)
    assert float(r_after[0]) == 0.0 and not bool(live[0])  # masked after the end


def test_the_observation_sees_q_and_lambda_of_a_hybrid_victim():
    layout = layouts.load("paper-8")
    p, th = jnp.array([-3.0, 1.0]), jnp.float32(0.3)
    hybrid = make_controller("hybrid")
    logic = hybrid.init(jnp.zeros((1, 2), jnp.uint32), p[None], th[None], layout, jnp.zeros(2))
    one = jax.tree_util.tree_map(lambda x: x[0], logic)
    obs = adversary.adversary_observation(layout, jnp.zeros(2), p, th, one, 5, 200)
    assert obs.shape == (adversary.OBS_SIZE,)
    assert float(obs[13]) == 2.0 * int(one.q) - 1.0
    np.testing.assert_allclose(np.asarray(obs[14:16]), np.asarray(layout.centres[int(one.lam)] - p), atol=1e-6)
    assert float(obs[16]) == -1.0 and float(obs[17]) == pytest.approx(5 / 200)
    plain = adversary.adversary_observation(layout, jnp.zeros(2), p, th, (), 4, 200)
    np.testing.assert_array_equal(np.asarray(plain[13:16]), [0, 0, 0])


def test_bad_configs_are_refused():
    with pytest.raises(MultiHyRLError, match="n_minibatches"):
        AdversaryConfig(n_minibatches=7).checked()
    with pytest.raises(MultiHyRLError, match="budget"):
        AdversaryConfig(eps_p=0.0).checked()
    with pytest.raises(MultiHyRLError, match="FIELD=VALUE"):
        AdversaryConfig().with_overrides(["nope=1"])
    with pytest.raises(MultiHyRLError, match="kind 'sa-ad'"):
        AdversaryConfig().with_overrides(["kind=sa-ad"])
    assert AdversaryConfig().with_overrides(["kind=pa-ad"]).n_actions == 2


def test_pa_ad_actor_applies_the_candidate_that_moves_the_action_farthest_along_the_direction():
    """`direction_candidates` lie in the square wave's orthant of each sample; `realise_direction` against the normal
    agent, from poses where some candidates flip its (saturated) action: each candidate's action computed on its
    own, the chosen one has the largest gain along d, the zero perturbation when none gains."""
    from multihyrl.sim.attacks import victim_actions

    layout = layouts.load("paper-4")
    victim = make_controller("normal")
    for k, m in ((1, -1.0), (2, 1.0)):
        cands = np.asarray(adversary.direction_candidates(k, 0.2, 0.1))
        assert cands.shape == (4, 3) and np.all(cands[0] == 0)
        np.testing.assert_allclose(cands[1], m * np.array([0.2, -0.2, 0.1]), rtol=1e-6)  # eq. 15's corner
        assert np.all(cands[:, 0] * m >= 0) and np.all(cands[:, 1] * m <= 0) and np.all(cands[:, 2] * m >= 0)
    gains_seen = []
    for k in (1, 2):
        cands = adversary.direction_candidates(k, 0.2, 0.0)
        for position, heading in (((3.0, -2.0), 2.5), ((1.5, 0.8), 2.0)):
            position, heading, t = jnp.array(position), jnp.float32(heading), 0.0
            batched = victim.init(jax.random.split(jax.random.PRNGKey(0), 1), position[None], heading[None], layout,
                                  layout.setpoint)
            logic = jax.tree_util.tree_map(lambda x: x[0], batched)  # one episode's
            actions = np.stack([np.asarray(victim_actions(victim, logic, layout, layout.setpoint,
                                                          position[None] + c[None, :2], heading + c[None, 2], t,
                                                          adversary.EVAL)[0][0]) for c in cands])
            for d in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
                m = np.asarray(adversary.realise_direction(jnp.asarray(d), cands, victim, logic, layout,
                                                           layout.setpoint, position, heading, t, adversary.EVAL))
                gains = (actions - actions[0]) @ np.asarray(d)
                index = int(np.flatnonzero(np.all(np.asarray(cands) == m, axis=1))[0])
                assert gains[index] == gains.max() and (gains.max() > 0 or index == 0)
                gains_seen.append(gains.max())
    assert max(gains_seen) > 0.5 and min(gains_seen) == 0  # both cases occur at these poses


def test_a_tiny_training_run_saves_an_adversary_that_attacks(tmp_path):
    from multihyrl.agents import parse_attack
    from multihyrl.learning.train import drive

    cfg = AdversaryConfig(victim="normal", total_steps=2 * 800, n_layouts=2, episodes_per_layout=2, pool_size=2,
                          min_obstacles=6, max_obstacles=7, n_minibatches=4)
    path = drive(adversary.trainer(cfg, make_controller(cfg.victim)), 0, tmp_path / "adv", progress=False,
                 name="adversary-normal")
    params, loaded, info = adversary.load_adversary(tmp_path / "adv")
    assert loaded == cfg and info["updates"] == 2 and info["training_layouts"] == ["random-6-seed1001",
                                                                                  "random-7-seed1002"]
    assert (tmp_path / "adv" / "curve.csv").read_text().count("\n") == 3
    layout = layouts.load("paper-4")
    attack = parse_attack(f"learned:{tmp_path / 'adv'}", layout)[0]
    assert isinstance(attack, LearnedAttack) and float(attack.eps_p) == 0.2
    starts = np.array([[-5.0, 1.0, 0.0], [-5.0, -1.0, 0.0]], np.float32)
    ev = evaluate(make_controller("normal"), layout, [attack], starts,
                  cfg=SimConfig(horizon=6, record_trajectory=True))
    dp = np.asarray(ev.raw.trace.perceived - ev.raw.trace.position[:, :-1])
    assert np.abs(dp).max() <= 0.2 + 1e-6 and np.abs(dp).max() > 0
    assert path.exists()
    with pytest.raises(MultiHyRLError, match="no adversary"):
        adversary.adversary_path(tmp_path / "missing")


def test_a_tiny_pa_ad_run_saves_a_director_whose_attack_is_its_actors_choice(tmp_path):
    """A PA-AD adversary trains (two updates), loads as `learned:` with its kind and candidates, and every
    perturbation it applies in the harness is one of the actor's candidates of that sample."""
    from multihyrl.agents import parse_attack
    from multihyrl.learning.train import drive

    cfg = AdversaryConfig(victim="normal", kind="pa-ad", total_steps=2 * 800, n_layouts=2, episodes_per_layout=2,
                          pool_size=2, min_obstacles=6, max_obstacles=7, n_minibatches=4)
    drive(adversary.trainer(cfg, make_controller(cfg.victim)), 0, tmp_path / "adv", progress=False, name="pa-ad")
    params, loaded, _ = adversary.load_adversary(tmp_path / "adv")
    assert loaded == cfg and params["log_std"].shape == (2,) and params["pi.out.weight"].shape[0] == 2
    layout = layouts.load("paper-4")
    attack = parse_attack(f"learned:{tmp_path / 'adv'}", layout)[0]
    assert isinstance(attack, LearnedAttack) and attack.kind == "pa-ad"
    starts = np.array([[-5.0, 1.0, 0.0], [-5.0, -1.0, 0.0]], np.float32)
    ev = evaluate(make_controller("normal"), layout, [attack], starts, cfg=SimConfig(horizon=8, record_trajectory=True))
    dp = np.asarray(ev.raw.trace.perceived - ev.raw.trace.position[:, :-1])  # (episodes, samples, 2)
    for k in range(dp.shape[1]):
        allowed = np.asarray(adversary.direction_candidates(k, 0.2, 0.0))[:, :2]
        assert np.all(np.min(np.abs(dp[:, k, None, :] - allowed[None]).max(axis=-1), axis=1) < 1e-5), k
    assert np.abs(dp).max() > 0
