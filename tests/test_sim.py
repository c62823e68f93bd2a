"""Sample-and-hold evaluation: eq. 15, hold semantics, outcome classification, batching."""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.env import integrate
from multihyrl.errors import MultiHyRLError
from multihyrl.sim import ConstantBias, SimConfig, SquareWave, UniformNoise, evaluate, parse_ics, square_wave_sign
from multihyrl.sim.evaluate import simulate_batch
from multihyrl.types import EpisodeOutcome as O


class Counter(NamedTuple):
    k: jax.Array  # (B,) int32: samples so far
    seen: jax.Array  # (B, 2): the last perceived position


@dataclass(frozen=True)
class Scripted:
    """Test controller: action = base + ramp * k at sample k (k kept in its logic state)."""

    base: tuple = (1.0, 0.0)
    ramp: tuple = (0.0, 0.0)
    name: str = "scripted"

    def init(self, keys, position, heading, layout, setpoint):
        return Counter(jnp.zeros(position.shape[0], jnp.int32), jnp.zeros_like(position))

    def act(self, logic, obs, position, heading, t, layout, setpoint):
        k = logic.k.astype(jnp.float32)[:, None]
        action = jnp.asarray(self.base, jnp.float32) + jnp.asarray(self.ramp, jnp.float32) * k
        return action, Counter(logic.k + 1, position)

    def summary(self, logic):
        return {"samples": logic.k}


jax.tree_util.register_dataclass(Scripted, data_fields=[], meta_fields=["base", "ramp", "name"])

EMPTY = layouts.Layout(centres=[(9.0, 9.0)], radii=0.3, name="far")


def run(controller, layout, starts, attack=SquareWave(0.0, 0.0), cfg=SimConfig(record_trajectory=True)):
    starts = jnp.asarray(starts, jnp.float32)
    n = starts.shape[0]
    batched = jax.tree_util.tree_map(lambda x: jnp.full((n,), x, jnp.float32), attack)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    return jax.tree_util.tree_map(np.asarray, simulate_batch(controller, layout, jnp.asarray(layout.setpoint),
                                                            starts, batched, keys, cfg))


def test_square_wave_sequence_and_perturbation():
    np.testing.assert_array_equal(np.asarray(square_wave_sign(jnp.arange(6))), [0, -1, 1, -1, 1, -1])
    # eq. 15: m_sgn(t) = sgn(cos(pi t / dt)) at t = k dt for k >= 1
    k = np.arange(1, 50)
    np.testing.assert_array_equal(np.asarray(square_wave_sign(k)), np.where(np.cos(np.pi * k) >= 0, 1.0, -1.0))
    a = SquareWave(0.2, 0.3)
    dp, dth = a.perturbation(1, None, None, None, None, None)
    np.testing.assert_allclose(np.asarray(dp), [-0.2, 0.2])
    np.testing.assert_allclose(float(dth), -0.3)
    dp, dth = a.perturbation(2, None, None, None, None, None)
    np.testing.assert_allclose(np.asarray(dp), [0.2, -0.2])
    np.testing.assert_allclose(float(dth), 0.3)
    dp, dth = a.perturbation(0, None, None, None, None, None)
    assert float(jnp.abs(dp).sum()) == 0 and float(dth) == 0
    dp, dth = UniformNoise(0.1, 0.2).perturbation(3, jax.random.PRNGKey(0), None, None, None, None)
    assert float(jnp.abs(dp).max()) <= 0.1 and abs(float(dth)) <= 0.2
    dp, dth = ConstantBias(0.1, -0.1, 0.05).perturbation(3, None, None, None, None, None)
    np.testing.assert_allclose(np.asarray(dp), [0.1, -0.1])
    np.testing.assert_allclose(float(dth), 0.05)


def test_a_fixed_signal_perturbs_exactly_as_the_attack_it_stands_for():
    """`as_signal` (one type for the square wave, uniform noise and a constant bias, batched together
    by `experiment robustness`): the same perturbation, bit for bit, at every sample and key."""
    from multihyrl.sim import as_signal

    for attack in (SquareWave(0.2, 0.3), UniformNoise(0.1, 0.2), ConstantBias(0.1, -0.1, 0.05), SquareWave(0.0, 0.0)):
        signal = as_signal(attack)
        for k in range(4):
            key = jax.random.fold_in(jax.random.PRNGKey(7), k)
            (dp, dth), (sp, sth) = (a.perturbation(k, key, None, None, None, None) for a in (attack, signal))
            np.testing.assert_array_equal(np.asarray(sp), np.asarray(dp))
            assert float(sth) == float(dth)
    with pytest.raises(TypeError):
        as_signal(object())


def test_controller_sees_the_perturbed_position():
    cfg = SimConfig(horizon=3, record_trajectory=True)
    out = run(Scripted(base=(0.0, 0.0)), EMPTY, [[3.0, 3.0, 0.0]], SquareWave(0.2, 0.0), cfg)
    np.testing.assert_allclose(out.trace.perceived[0], [[3.0, 3.0], [2.8, 3.2], [3.2, 2.8]], atol=1e-6)


def test_hold_semantics():
    """The input changes only at samples: the trajectory is the exact hold of each sample's input."""
    cfg = SimConfig(horizon=6, record_trajectory=True)
    ctrl = Scripted(base=(0.5, -0.4), ramp=(0.1, 0.2))
    out = run(ctrl, EMPTY, [[-3.0, 1.0, 0.4]], cfg=cfg)
    p, th = np.array([-3.0, 1.0]), 0.4
    for k in range(6):
        action = np.array([0.5, -0.4]) + np.array([0.1, 0.2]) * k
        np.testing.assert_allclose(out.trace.action[0, k], np.clip(action, -1, 1), atol=1e-6)
        p, th = integrate(p, th, action, 0.05)
        np.testing.assert_allclose(out.trace.position[0, k + 1], np.asarray(p), atol=2e-5)


def test_outcomes_on_constructed_cases():
    layout = layouts.Layout(centres=[(0.0, 0.0)], radii=0.5, setpoint=(5.0, 0.0), name="one")
    cases = [[-3.0, 0.0, 0.0],  # straight into the obstacle: collision
             [-3.0, 2.0, 0.0]]  # passes above it, ends 5.0 past p*'s x: stuck
    out = run(Scripted(base=(1.0, 0.0)), layout, cases)
    assert out.outcome.tolist() == [O.COLLISION, O.STUCK]
    assert out.stats["samples"].tolist() == [50, 200]  # the logic freezes when the episode ends
    assert out.time[0] == pytest.approx(2.5, abs=1e-4)  # boundary at x = -0.5 reached after 2.5 s
    # stop in front of it: stuck; hover 0.3 from p*: settled
    out = run(Scripted(base=(0.0, 0.0)), layout, [[-1.5, 0.0, 0.0], [5.3, 0.0, 0.0]])
    assert out.outcome.tolist() == [O.STUCK, O.SETTLED]
    np.testing.assert_allclose(out.final_distance, [6.5, 0.3], atol=1e-5)
    # leaving the world
    out = run(Scripted(base=(1.0, 0.0)), layout, [[9.0, 5.0, 0.0]])
    assert out.outcome.tolist() == [O.OUT_OF_BOUNDS] and out.time[0] == pytest.approx(1.0, abs=1e-4)


def test_events_between_samples():
    """Grazing an obstacle, or crossing the 0.1-ball, between two samples still counts."""
    layout = layouts.Layout(centres=[(0.0, 0.0)], radii=0.5, setpoint=(0.0, -5.0), name="graze")
    # at y = 0.4999 the chord is inside only for |x| < 0.01; samples land at x = -0.025, 0.025
    start = [[-1.025, 0.4999, 0.0]]
    for substeps in (1, 10):
        out = run(Scripted(base=(1.0, 0.0)), layout, start, cfg=SimConfig(substeps=substeps))
        assert out.outcome.tolist() == [O.COLLISION], substeps
    through = layouts.Layout(centres=[(9.0, 9.0)], radii=0.3, setpoint=(0.0, 0.05), name="ball")
    out = run(Scripted(base=(1.0, 0.0)), through, [[-1.025, 0.0, 0.0]], cfg=SimConfig(substeps=1))
    assert out.outcome.tolist() == [O.REACHED]
    assert out.time[0] == pytest.approx((1.025 - np.sqrt(0.1**2 - 0.05**2)), abs=1e-4)


def test_batched_and_one_by_one_agree():
    layout = layouts.load("paper-4")
    starts = parse_ics("circle:7:6", (0.0, 0.0))
    ctrl = Scripted(base=(1.0, 0.3), ramp=(0.0, -0.01))
    attacks = [SquareWave(0.0, 0.0), SquareWave(0.2, 0.1)]
    ev = evaluate(ctrl, layout, attacks, starts, seed=3)
    for i, a in enumerate(attacks):
        for j in range(len(starts)):
            one = evaluate(ctrl, layout, [a], starts[j:j + 1], seed=3)
            assert one.raw.outcome[0] == ev.setting(i).outcome[j]
            np.testing.assert_allclose(one.raw.final_position[0], ev.setting(i).final_position[j], atol=1e-6)


def test_initial_conditions():
    ics = parse_ics("paper", (0.0, 0.0))
    assert ics.shape == (100, 3)
    np.testing.assert_allclose(np.hypot(ics[:, 0], ics[:, 1]), 7.0, atol=1e-5)
    np.testing.assert_allclose(ics[25, :2], [0.0, 7.0], atol=1e-5)
    np.testing.assert_allclose(ics[25, 2], -np.pi / 2, atol=1e-5)
    assert parse_ics("grid:-1:1:-1:1:3", (0.0, 0.0)).shape == (9, 3)


def test_circle_phase_gives_starts_off_the_paper_ones():
    """circle:R:N:PHASE: angles 2 pi (k + PHASE) / N; phase 0 is the paper's set, 300 starts at
    phase 0.5 all lie between the paper's (for validation on the paper's layouts)."""
    from multihyrl.sim.ics import parse

    paper = parse("paper", (0.0, 0.0))
    np.testing.assert_array_equal(parse("circle:7:100:0", (0.0, 0.0)), paper)
    off = parse("circle:7:300:0.5", (0.0, 0.0))
    assert off.shape == (300, 3)
    np.testing.assert_allclose(np.linalg.norm(off[:, :2], axis=1), 7.0, rtol=1e-6)
    gap = np.min(np.linalg.norm(off[:, None, :2] - paper[None, :, :2], axis=-1))
    np.testing.assert_allclose(gap, 2 * 7.0 * np.sin(np.pi / 600), rtol=1e-4)  # half a 1.2 degree step
    for bad in ("circle:7:100:0.5:1:2", "circle:7:0", "circle:7:x", "circle:7:100:0:x"):
        with pytest.raises(MultiHyRLError):
            parse(bad, (0.0, 0.0))


def test_circle_turn_rotates_only_the_heading():
    """circle:R:N:PHASE:TURN: the same positions as without TURN, each heading turned by TURN
    (wrapped to [-pi, pi)); TURN = pi faces away from p*."""
    from multihyrl.sim.ics import parse

    setpoint = (1.0, -2.0)
    toward = parse("circle:7:40", setpoint)
    away = parse(f"circle:7:40:0:{np.pi}", setpoint)
    np.testing.assert_array_equal(away[:, :2], toward[:, :2])
    assert np.all(np.abs(away[:, 2]) <= np.pi + 1e-6)
    facing = np.stack([np.cos(away[:, 2]), np.sin(away[:, 2])], axis=1)
    outward = (away[:, :2] - np.asarray(setpoint)) / 7.0
    np.testing.assert_allclose(facing, outward, atol=1e-5)
    quarter = parse("circle:7:40:0:0.5", setpoint)
    np.testing.assert_allclose(np.cos(quarter[:, 2] - toward[:, 2]), np.cos(0.5), atol=1e-5)


def test_agent_and_layout_names_do_not_cost_a_compile():
    """Names are static pytree fields; `evaluate` blanks them, so two agents (or layouts) that
    differ only in name share one compiled simulation, and the results keep their names."""
    from dataclasses import replace

    from multihyrl.artifacts import load_policy
    from multihyrl.sim import PolicyController

    layout = layouts.load("paper-4")
    policy = load_policy("normal")
    a = PolicyController(replace(policy, name="first"), name="first")
    b = PolicyController(replace(policy, name="second"), name="second")
    cfg = SimConfig(horizon=3)
    starts = np.array([[-6.0, 0.5, 0.0]], np.float32)
    ev_a = evaluate(a, layout, [SquareWave(0.1, 0.0)], starts, agent="first", cfg=cfg)
    size = simulate_batch._cache_size()
    ev_b = evaluate(b, layout.replace(name="renamed"), [SquareWave(0.1, 0.0)], starts, agent="second", cfg=cfg)
    assert simulate_batch._cache_size() == size
    assert ev_b.layout.name == "renamed" and ev_a.agent == "first"
    np.testing.assert_array_equal(ev_a.raw.outcome, ev_b.raw.outcome)


def test_hybrid_variants_share_one_compile():
    """The focus rule's band and the hysteresis flag are data, and `evaluate` reduces the sets to
    what a simulation reads: MultiHyRL, its band rule, its ablation and the authors' agent (whose
    sets' partition differs only in build-only constants; with the default's e_p cap, a compile-time
    constant) run one compiled simulation, and still differ."""
    from multihyrl.agents import make_controller
    from multihyrl.hybrid.supervisor import HybridController

    layout = layouts.load("paper-4")
    cfg = SimConfig(horizon=200)
    starts = np.array([[-6.0, 0.5, 0.0], [-5.0, -1.0, 0.3]], np.float32)
    runs = {}
    for spec in ("hybrid", "hybrid:band=0.85", "hybrid:hysteresis=off", "authors-hybrid:e_p_cap=6"):
        runs[spec] = evaluate(make_controller(spec), layout, [SquareWave(0.2, 0.0)], starts, cfg=cfg)
        if spec == "hybrid":
            size = simulate_batch._cache_size()
    assert simulate_batch._cache_size() == size
    final = {spec: np.asarray(ev.raw.final_position) for spec, ev in runs.items()}
    assert not np.array_equal(final["hybrid"], final["authors-hybrid:e_p_cap=6"])
    assert not np.array_equal(final["hybrid"], final["hybrid:hysteresis=off"])
    lam = {spec: np.asarray(ev.raw.stats["lambda_switches"]) for spec, ev in runs.items()}
    assert not (np.array_equal(final["hybrid"], final["hybrid:band=0.85"]) and np.array_equal(lam["hybrid"],
                                                                                             lam["hybrid:band=0.85"]))
    hybrid = make_controller("hybrid")
    with pytest.raises(ValueError, match="centre_line"):
        HybridController(hybrid.pi0, hybrid.pi1, hybrid.sets, hysteresis=False)


def test_every_shipped_hybrid_variant_reaches_p_star_from_every_fig6_start_without_noise():
    """The MultiHyRL agents the package ships and its experiments run by default (`hybrid`, the band rule of
    `experiment robustness`, the one-obstacle pair, the authors' pi_q) succeed from each of Fig. 6's 100
    starts on `paper-8` and `paper-10` when nothing perturbs them."""
    from multihyrl.agents import make_controller
    from multihyrl.robustness import BAND

    failed = {}
    for name in ("paper-8", "paper-10"):
        layout = layouts.load(name)
        starts = parse_ics("paper", np.asarray(layout.setpoint))
        for agent in ("hybrid", f"hybrid:band={BAND:g}", "hybrid-one-obstacle", "authors-hybrid"):
            raw = evaluate(make_controller(agent), layout, [SquareWave(0.0, 0.0)], starts).raw
            ok = (raw.outcome == O.REACHED) | (raw.outcome == O.SETTLED)
            failed[(name, agent)] = np.flatnonzero(~ok).tolist()
    assert all(not v for v in failed.values()), failed
