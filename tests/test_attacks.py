"""Attacks beyond eq. 15, the ablation without hysteresis, and the certified budget."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.agents import make_controller, parse_attack
from multihyrl.hybrid.supervisor import HybridLogic, memoryless_mode
from multihyrl.sim import SimConfig, evaluate
from multihyrl.sim.attacks import (
    ActionAttack,
    LookaheadAttack,
    RecedingHorizonAttack,
    SwitchAttack,
    box_offsets,
)
from multihyrl.sim.noise import ConstantBias, SquareWave
from multihyrl.types import Attack, EpisodeOutcome


@pytest.fixture(scope="module")
def hybrid():
    return make_controller("hybrid")


def _recorded_perturbations(controller, attack: Attack, layout, starts, horizon=4):
    """The perceived minus the true positions at every sample (B, K, 2)."""
    ev = evaluate(controller, layout, [attack], starts, cfg=SimConfig(horizon=horizon, record_trajectory=True))
    return ev.raw.trace.perceived - ev.raw.trace.position[:, :-1]


@pytest.mark.parametrize("kind", ["lookahead", "switch"])
def test_search_attacks_stay_in_their_box(hybrid, kind):
    layout = layouts.load("paper-4")
    attack = parse_attack(f"{kind}:0.15,0.1", layout)[0]
    starts = np.array([[-3.4, -1.2, 0.0]], np.float32)
    dp = _recorded_perturbations(hybrid, attack, layout, starts)
    assert np.all(np.abs(dp) <= 0.15 + 1e-6) and np.all(dp[:, 0] == 0)  # sample 0 is noiseless
    assert np.abs(dp[:, 1:]).max() > 0.05  # and the attack does something afterwards


def test_the_box_offsets_of_bias():
    assert len(box_offsets(0.2, 0.0)) == 8 and len(box_offsets(0.0, 0.3)) == 2 and len(box_offsets(0.2, 0.1)) == 26
    assert all(max(abs(o[0]), abs(o[1])) <= 0.2 and abs(o[2]) <= 0.1 for o in box_offsets(0.2, 0.1))
    assert [type(a).__name__ for a in parse_attack("bias:0.2,0", layouts.load("paper-4"))] == ["ConstantBias"] * 8


def test_action_attack_maximises_the_action_change():
    """On one state, the chosen perturbation moves the action at least as far as any candidate."""
    controller = make_controller("normal")
    layout = layouts.load("paper-4")
    attack = ActionAttack(eps_p=0.2, eps_xi=0.0, layout=layout, setpoint=layout.schedule())
    p, th = layouts.pose_facing_obstacle(layout, (0.0, 0.0), gap=1.2, turn=0.0)  # facing the obstacle: a split
    position, heading, key = jnp.asarray(p, jnp.float32), jnp.float32(th), jax.random.PRNGKey(0)
    logic = controller.init(jnp.zeros((1, 2), jnp.uint32), position[None], heading[None], layout, jnp.zeros(2))
    one = jax.tree_util.tree_map(lambda x: x[0], logic)
    dp, dth = attack.perturbation(3, key, position, heading, controller, one)
    cand = attack.candidates(key, 3)
    actions, _ = attack.victim(cand, position, heading, controller, one, jnp.zeros(2), 0.15)
    change = np.linalg.norm(np.asarray(actions - actions[0]), axis=-1)
    chosen = int(np.argmin(np.linalg.norm(np.asarray(cand[:, :2] - dp), axis=-1)))
    assert change[chosen] == pytest.approx(change.max()) and change.max() > 0


def test_switch_forces_a_q_jump_where_the_box_allows(hybrid):
    """In the overlap near paper-4's obstacle 1, 0.15 from M^ext_1 \\ M^ext_0, with q = 0: the attack
    picks a perceived position in the other set only (a forced jump of q)."""
    layout = layouts.load("paper-4")
    sets, target = hybrid.sets, jnp.zeros(2)
    grid = jnp.stack(jnp.meshgrid(jnp.linspace(-3.5, -1.0, 60), jnp.linspace(-3.5, -1.0, 60)), -1).reshape(-1, 2)
    members = np.asarray(sets.members(layout, target, grid))  # (P, 2, N)
    lam = 0
    both = members[:, 0, lam] & members[:, 1, lam]
    only1 = members[:, 1, lam] & ~members[:, 0, lam]
    from scipy.spatial.distance import cdist

    d = cdist(np.asarray(grid)[both], np.asarray(grid)[only1]).min(axis=1)
    position = jnp.asarray(np.asarray(grid)[both][np.argmin(np.abs(d - 0.15))])  # in the overlap, 0.15 from M_1 only
    attack = SwitchAttack(eps_p=0.3, eps_xi=0.0, layout=layout, setpoint=layout.schedule(), random_candidates=32)
    logic = HybridLogic(q=jnp.int32(0), lam=jnp.int32(lam), key=jax.random.PRNGKey(1), q_switches=jnp.int32(0),
                        lambda_switches=jnp.int32(0), side=jnp.int32(0), turn_holds=jnp.int32(0),
                        against=jnp.int32(0), relative=jnp.zeros(2, jnp.float32))
    dp, _ = attack.perturbation(5, jax.random.PRNGKey(2), position, jnp.float32(0.0), hybrid, logic)
    seen = np.asarray(sets.members(layout, target, (position + dp)[None]))[0]
    assert seen[1, lam] and not seen[0, lam]  # q must jump to 1 there
    # the normal agent has no sets: no perturbation
    normal = make_controller("normal")
    dp, dth = attack.perturbation(5, jax.random.PRNGKey(2), position, jnp.float32(0.0), normal, ())
    assert float(jnp.abs(dp).sum()) == 0 and float(dth) == 0


def test_the_ablation_q_depends_on_the_perceived_position_alone():
    ablation = make_controller("hybrid:hysteresis=off")
    assert not ablation.hysteresis and ablation.centre_line.shape == (3,)
    layout = layouts.load("paper-8")
    points = jax.random.uniform(jax.random.PRNGKey(0), (64, 2), minval=-6, maxval=6)
    q1 = memoryless_mode(ablation.sets, ablation.centre_line, layout, jnp.zeros(2), points, jnp.int32(2))
    # any prior logic state: the same q from the same perceived positions (and focus)
    n = points.shape[0]
    for q_before in (0, 1):
        logic = HybridLogic(q=jnp.full(n, q_before, jnp.int32), lam=jnp.full(n, 2, jnp.int32),
                            key=jax.random.split(jax.random.PRNGKey(3), n), q_switches=jnp.zeros(n, jnp.int32),
                            lambda_switches=jnp.zeros(n, jnp.int32), side=jnp.zeros(n, jnp.int32),
                            turn_holds=jnp.zeros(n, jnp.int32), against=jnp.zeros(n, jnp.int32),
                            relative=jnp.zeros((n, 2), jnp.float32))
        after = ablation._jump(logic, points, 0.0, layout, jnp.zeros(2))
        expected = memoryless_mode(ablation.sets, ablation.centre_line, layout, jnp.zeros(2), points, after.lam)
        np.testing.assert_array_equal(np.asarray(after.q), np.asarray(expected))
    assert 0 < int(q1.sum()) < n  # both sides of the centre line occur


def test_certified_budget_on_paper_8(hybrid):
    from multihyrl.hybrid.sets import certified_budgets

    c = certified_budgets(hybrid.sets, layouts.load("paper-8"), resolution=0.05)
    assert 0.15 < c["eps_star_q"] < 0.3  # the overlap band is about 0.6 wide in the world
    assert c["eps_star_lambda"] < 0.05  # the relaxed Voronoi cells do not overlap on a bisector
    assert c["eps_star_q"] == pytest.approx(c["gap_q"] / (2 * np.sqrt(2)), abs=1e-3)
    # obstacles numbered from 1, as in messages and figures: per obstacle and per pair
    per_obstacle = c["gap_q_per_obstacle"]
    assert list(per_obstacle) == [str(k) for k in range(1, 9)] and min(per_obstacle.values()) == c["gap_q"]
    assert all(1 <= k <= 8 for k in c["narrowest_lambda_pair"]) and all(
        1 <= int(a) < int(b) <= 8 for a, b in (pair.split("-") for pair in c["gap_lambda_per_pair"]))


def test_lookahead_attack_is_a_search_attack():
    layout = layouts.load("paper-4")
    attack = parse_attack("lookahead:0.1,0", layout)[0]
    assert isinstance(attack, LookaheadAttack) and attack.label == "lookahead(0.1,0)"


def _start_state(controller, layout, start):
    position, heading = jnp.asarray(start[:2], jnp.float32), jnp.float32(start[2])
    logic = controller.init(jnp.zeros((1, 2), jnp.uint32), position[None], heading[None], layout, layout.setpoint)
    return position, heading, jax.tree_util.tree_map(lambda x: x[0], logic)


@pytest.mark.parametrize("alternate, harness", [(False, ConstantBias(0.2, -0.2, 0.0)), (True, SquareWave(0.2, 0.0))])
def test_the_mpc_rollout_is_the_harness_closed_loop(alternate, harness):
    """A candidate's rollout from the start scores exactly what `evaluate` gives for the same
    perturbations over the same number of samples (policy, hold, dynamics and events as the harness)."""
    controller, layout = make_controller("normal"), layouts.load("paper-4")
    start = np.array([-6.0, 1.0, -0.15], np.float32)
    attack = RecedingHorizonAttack(eps_p=0.2, eps_xi=0.0, layout=layout, setpoint=layout.schedule(), horizon=12)
    position, heading, logic = _start_state(controller, layout, start)
    score = attack.rollout_scores(0, jnp.array([[1.0, -1.0, 1.0]]), jnp.array([alternate]), position, heading,
                                  controller, logic)
    ep = evaluate(controller, layout, [harness], start[None], cfg=SimConfig(horizon=12)).raw
    failed = ep.outcome[0] in (EpisodeOutcome.COLLISION, EpisodeOutcome.OUT_OF_BOUNDS)
    expected = (10.0 * failed - 10.0 * (ep.outcome[0] == EpisodeOutcome.REACHED) + ep.final_distance[0]
                - 2.0 * min(ep.min_clearance[0], 1.0))
    assert float(score[0]) == pytest.approx(float(expected), abs=1e-5)


def test_mpc_applies_the_first_element_of_its_best_rollout():
    controller, layout = make_controller("normal"), layouts.load("paper-4")
    attack = RecedingHorizonAttack(eps_p=0.2, eps_xi=0.1, layout=layout, setpoint=layout.schedule(), horizon=6,
                                   refine=0)
    assert parse_attack("mpc:0.2,0.1", layout)[0].label == "mpc(0.2,0.1)"
    p, th = layouts.pose_facing_obstacle(layout, (0.0, 0.0), gap=1.2, turn=0.0)
    position, heading, logic = _start_state(controller, layout, np.array([*p, th], np.float32))
    key = jax.random.PRNGKey(3)
    dp, dth = attack.perturbation(5, key, position, heading, controller, logic)
    u, alternate = attack._first_batch(jax.random.split(key)[0])
    scores = attack.rollout_scores(5, u, alternate, position, heading, controller, logic)
    first = attack.sequences(5, u, alternate)[:, 0]
    best = first[int(jnp.argmax(scores))]
    assert np.allclose(np.asarray(dp), np.asarray(best[:2])) and float(dth) == pytest.approx(float(best[2]))
    assert np.all(np.abs(np.asarray(first)) <= np.array([0.2, 0.2, 0.1]) + 1e-7)
    assert float(jnp.max(scores)) > float(jnp.min(scores))  # the candidates' closed loops differ
    zero_dp, zero_dth = attack.perturbation(0, key, position, heading, controller, logic)
    assert not np.any(np.asarray(zero_dp)) and float(zero_dth) == 0.0  # sample 0 is noiseless


def test_the_band_rule_certifies_lambda(hybrid):
    """The band rule's measured eps*_lambda matches its bound beta / (4 sqrt 2) on paper-8,
    where the paper's rule gives about 0 (its close pair is 3.19 apart)."""
    from multihyrl.hybrid.sets import certified_budgets

    c = certified_budgets(hybrid.sets.with_band(0.85), layouts.load("paper-8"), resolution=0.05)
    assert c["eps_star_lambda_bound"] == pytest.approx(0.85 / (4 * np.sqrt(2)), abs=1e-4)  # with the release
    assert c["eps_star_lambda"] >= c["eps_star_lambda_bound"] - 0.05 / np.sqrt(2)  # one raster cell


def test_band_rule_cells_and_nearest_first_gamma():
    from multihyrl.hybrid.supervisor import jump_map
    from multihyrl.hybrid.voronoi import VoronoiConfig, relaxed_cells

    centres = jnp.array([[-2.0, 0.0], [2.0, 0.0]])
    cells = relaxed_cells(centres, 0.5, jnp.array([[0.3, 0.0], [0.5, 0.0], [-1.5, 0.0]]), VoronoiConfig(band=0.8))
    # d_0 - d_1 = 0.6 (within the band: both), 1.0 (beyond it: obstacle 1 only), -3.0 (obstacle 0 only)
    np.testing.assert_array_equal(np.asarray(cells), [[True, True], [False, True], [True, False]])
    members = jnp.array([[True, True, True], [True, True, True]])
    # lambda = 2 is kept while admissible; Gamma picks the nearest given, not a random one
    assert int(jump_map(members, 0, 2, jax.random.PRNGKey(0), nearest=1)[1]) == 2
    members = members.at[:, 2].set(False)
    assert [int(jump_map(members, 0, 2, jax.random.PRNGKey(s), nearest=1)[1]) for s in range(8)] == [1] * 8


def test_band_rule_releases_an_obstacle_behind_the_vehicle_for_the_nearest_in_front():
    """Obstacle l is behind where |p - p*| < |c_l - p*| - r_l; under the band rule its cell drops p while
    the nearest obstacle is in front (`voronoi.released_behind`), and never when that one is behind too."""
    from multihyrl.hybrid.voronoi import VoronoiConfig, relaxed_cells

    centres = jnp.array([[4.0, 0.0], [2.0, 1.2]])  # obstacle 0 passed first on the way to p* = 0
    cfg, p_star = VoronoiConfig(band=0.85), jnp.zeros(2)
    p = jnp.array([[3.2, 1.0]])  # |p| = 3.35 < |c_0| - r = 3.5: behind; d_0 = 0.78, d_1 = 0.71: both in the band
    assert np.asarray(relaxed_cells(centres, 0.5, p, cfg)).tolist() == [[True, True]]
    assert np.asarray(relaxed_cells(centres, 0.5, p, cfg, p_star)).tolist() == [[False, True]]
    # both behind (|p| = 1.0 < 1.83 and 3.5): nothing released, the band rule as it is
    q = jnp.array([[1.0, 0.1]])
    np.testing.assert_array_equal(relaxed_cells(centres, 0.5, q, cfg, p_star), relaxed_cells(centres, 0.5, q, cfg))
    # the paper's rule (band 0) does not read p*
    paper = VoronoiConfig()
    np.testing.assert_array_equal(relaxed_cells(centres, 0.5, p, paper, p_star), relaxed_cells(centres, 0.5, p, paper))


def test_band_rule_stops_lambda_chatter_under_the_switch_attack():
    """On paper-8's close pair, the switch attack at eps_p = 0.2 makes lambda flip under the
    paper's rule; with band 1.2 (eps*_lambda >= 1.2 / (4 sqrt 2) = 0.21) lambda changes at most N - 1
    times while the true position is held."""
    layout = layouts.load("paper-8")
    p = jnp.asarray(layout.centres[0] + layout.centres[4]) / 2  # on the bisector of obstacles 1 and 5
    counts = {}
    for spec in ("hybrid", "hybrid:band=1.2"):
        controller = make_controller(spec)
        attack = SwitchAttack(eps_p=0.2, eps_xi=0.0, layout=layout, setpoint=layout.schedule())
        logic = controller.init(jnp.zeros((1, 2), jnp.uint32), p[None], jnp.zeros(1), layout, jnp.zeros(2))
        from multihyrl.sim.simulate import perceive

        def sample(logic, k, controller=controller, attack=attack):
            """One sample with the true position held at p: the attack, the perception, the supervisor."""
            one = jax.tree_util.tree_map(lambda x: x[0], logic)
            dp, dth = attack.perturbation(k, jax.random.PRNGKey(k), p, jnp.float32(0.0), controller, one)
            seen = (p + dp)[None]
            obs = perceive(layout, jnp.zeros(2), seen, jnp.zeros(1) + dth, k * 0.05, SimConfig().env)
            return controller.act(logic, obs, seen, jnp.zeros(1) + dth, k * 0.05, layout, jnp.zeros(2))[1], None

        logic, _ = jax.lax.scan(sample, logic, jnp.arange(1, 41))
        counts[spec] = int(logic.lambda_switches[0])
    assert counts["hybrid:band=1.2"] <= layout.n_obstacles - 1
    assert counts["hybrid"] > 10, counts


def test_a_small_robustness_grid_end_to_end(tmp_path):
    """A MultiHyRL agent under a fixed, a search and a learned attack, two budgets: rows, worst, certificate,
    figure (the normal agent under every kind: `test_shared_simulations_give_each_attack_its_own_outcomes`)."""
    import json

    from conftest import assert_figure
    from multihyrl import robustness as R

    cfg = R.RobustnessConfig(agents=("hybrid:band=0.85",), attacks=("square", "switch", "learned:adversary-normal"),
                             layouts=("paper-4",), ics="circle:7:2", budgets_override=((0.0, 0.0), (0.2, 0.0)))
    assert cfg.facing == ("towards", "away") and cfg.env_of("away").horizon == 2 * cfg.env_of("towards").horizon
    result = R.run(tmp_path, cfg, progress=False)
    doc = json.loads((tmp_path / "robustness.json").read_text())
    learned = [r for r in doc["rows"] if r["attack"] == "learned:adversary-normal"]
    assert [(r["agent"], r["eps_p"], r["facing"]) for r in learned] == [("hybrid:band=0.85", 0.2, "towards"),
                                                                       ("hybrid:band=0.85", 0.2, "away")]
    for agent in cfg.agents:
        for eps in (0.0, 0.2):
            for facing in cfg.facing:  # worst is taken per start, so within one facing
                rows = {r["attack"]: r for r in doc["rows"]
                        if r["agent"] == agent and r["eps_p"] == eps and r["facing"] == facing}
                assert rows["worst"]["success"] <= min(r["success"] for k, r in rows.items() if k != "worst")
                assert rows["square"]["episodes"] == 2
    assert {s["facing"] for s in doc["summary"]} == {"towards", "away"}
    assert doc["certified"]["paper-4"]["eps_star_lambda_band_0.85"] >= 0.29
    assert_figure(result["figure"])


def test_starts_turned_away_face_away_from_p_star():
    from multihyrl import robustness as R
    from multihyrl.errors import MultiHyRLError
    from multihyrl.sim.ics import circle

    starts = circle((0.0, 0.0), 7.0, 8)
    away = R.turned_away(starts)
    np.testing.assert_array_equal(away[:, :2], starts[:, :2])
    to_goal = np.arctan2(-away[:, 1], -away[:, 0])
    np.testing.assert_allclose(np.abs(np.angle(np.exp(1j * (away[:, 2] - to_goal)))), np.pi, atol=1e-5)
    with pytest.raises(MultiHyRLError, match="--facing"):
        R.RobustnessConfig(facing=("sideways",))


def test_shared_simulations_give_each_attack_its_own_outcomes():
    """`experiment robustness` shares simulations (`run_every_attack`): the zero budget once for all
    kinds, the three fixed signals in one batch. Each kind's outcomes and switch counts equal those
    of its own run (`run_attack`) here, the clearances to float rounding (a different batch shape
    rounds differently, which a closed loop can amplify elsewhere)."""
    from multihyrl import robustness as R
    from multihyrl.sim.ics import for_layout

    layout = layouts.load("paper-4")
    starts, controller, sim = for_layout("circle:7:2", layout), make_controller("normal"), SimConfig()
    budgets, kinds = [(0.0, 0.0), (0.2, 0.0)], ("square", "uniform", "bias", "lookahead")
    shared = R.run_every_attack(controller, "normal", layout, kinds, budgets, starts, 0, sim)
    assert sorted(shared) == sorted(kinds)
    for kind in kinds:
        own = R.run_attack(controller, "normal", layout, kind, budgets, starts, 0, sim)
        assert sorted(shared[kind]) == sorted(own)
        np.testing.assert_array_equal(shared[kind]["outcome"], own["outcome"])
        np.testing.assert_allclose(shared[kind]["min_clearance"], own["min_clearance"], atol=1e-6)
    assert not np.array_equal(shared["square"]["outcome"][1], shared["square"]["outcome"][0]) or \
        not np.array_equal(shared["square"]["min_clearance"][1], shared["square"]["min_clearance"][0])


def test_a_grid_of_one_budget_per_sweep_is_drawn_as_dots(tmp_path, monkeypatch):
    from conftest import assert_figure
    from multihyrl import robustness as R

    def row(agent, attack, ep, exi, facing, k):
        return {"agent": agent, "attack": attack, "eps_p": ep, "eps_xi": exi, "facing": facing, "episodes": 20,
                "success": k, "success_rate": k / 20, "ci95": [max(0.0, k / 20 - 0.1), min(1.0, k / 20 + 0.1)]}

    summary = [row(a, k, ep, exi, f, 15) for a in ("normal", "hybrid") for k in ("square", "worst")
               for ep, exi in ((0.2, 0.0), (0.0, 0.3)) for f in ("towards", "away")]
    calls, real = [], R.plot_budget_points
    monkeypatch.setattr(R, "plot_budget_points", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert_figure(R.plot(summary, tmp_path / "dots.png"))
    assert calls == [1]
