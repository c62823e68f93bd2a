"""Sec. 4.4 / docs/METHOD.md §12: the set-restricted task of pi_q (starts and the barrier's clearance)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl import sets as S
from multihyrl.artifacts import ROOT
from multihyrl.hybrid.policies import (
    Clutter,
    Pursuit,
    Sway,
    moving_set_clearance,
    sample_sway,
    set_clearance,
    set_task,
    setpoint_at,
    swayed_centre,
    world_clearance,
)

pytestmark = pytest.mark.skipif(not (ROOT / "sets" / "sets.npz").exists(), reason="sets not shipped")


@pytest.fixture(scope="module")
def sets():
    return S.load()


def _starts(task, n=2000, seed=0):
    states = jax.jit(jax.vmap(task.initial_state))(jax.random.split(jax.random.PRNGKey(seed), n))
    return np.asarray(states.position), np.asarray(states.heading)


@pytest.mark.parametrize("q", [0, 1])
def test_starts_lie_in_the_set_near_the_obstacle(sets, q):
    pos, heading = _starts(set_task(sets, q))
    obstacle = np.array([-2.0, 0.0])
    assert np.all(np.linalg.norm(pos - obstacle, axis=1) < 4.0)  # 2 w_bev
    assert np.all(np.linalg.norm(pos - obstacle, axis=1) > 0.55)  # 1.1 r
    assert np.all(np.asarray(sets.in_canonical(q, jnp.asarray(pos))))
    towards = np.arctan2(-pos[:, 1], -pos[:, 0])
    off = np.angle(np.exp(1j * (heading - towards)))
    assert np.all(np.abs(off) <= np.pi / 2 + 1e-5)
    # both sides of the obstacle's centre line are not equally likely: M^ext_q is one-sided
    side = pos[:, 1] > 0
    assert (side.mean() > 0.6) if q == 0 else (side.mean() < 0.4)


def test_critical_start_fraction(sets):
    cp = np.asarray(sets.critical_points)
    uniform, _ = _starts(set_task(sets, 0))
    focused, _ = _starts(set_task(sets, 0, critical_start_fraction=0.5))
    near = lambda p: np.min(np.linalg.norm(p[:, None] - cp[None], axis=-1), axis=1) < sets.partition.rho  # noqa: E731
    assert near(uniform).mean() < 0.15 and 0.4 < near(focused).mean() < 0.7
    only, _ = _starts(set_task(sets, 1, critical_start_fraction=1.0))
    assert np.all(near(only)) and np.all(np.asarray(sets.in_canonical(1, jnp.asarray(only))))
    with pytest.raises(ValueError):
        set_task(sets, 0, critical_start_fraction=1.5)


def test_far_start_fraction(sets):
    far_only, heading = _starts(set_task(sets, 0, far_start_fraction=1.0, clutter=Clutter(max_partners=3)))
    distance = np.linalg.norm(far_only, axis=1)  # p* is the origin
    assert np.all(distance > 6.0) and np.all(np.abs(far_only) < 9.0)  # beyond start_setpoint_max, in the box
    assert distance.max() > 9.0  # reaches towards the box's corners
    assert np.all(np.asarray(sets.in_canonical(0, jnp.asarray(far_only))))
    off = np.angle(np.exp(1j * (heading - np.arctan2(-far_only[:, 1], -far_only[:, 0]))))
    assert np.all(np.abs(off) <= np.pi / 2 + 1e-5)
    mixed, mixed_heading = _starts(set_task(sets, 1, far_start_fraction=0.25, far_start_heading="away"))
    far = np.linalg.norm(mixed, axis=1) > 6.0
    assert 0.18 < far.mean() < 0.32
    # "away": p* lies behind the far starts; the near ones keep the heading towards p*
    off = np.abs(np.angle(np.exp(1j * (mixed_heading - np.arctan2(-mixed[:, 1], -mixed[:, 0])))))
    assert np.all(off[far] >= np.pi / 2 - 1e-5) and np.all(off[~far] <= np.pi / 2 + 1e-5)
    with pytest.raises(ValueError):
        set_task(sets, 0, far_start_fraction=-0.1)
    with pytest.raises(ValueError):
        set_task(sets, 0, far_start_fraction=0.5, far_start_heading="sideways")


def test_pursuit_moves_the_setpoint_away_from_the_obstacle(sets):
    """A moving p* (docs/METHOD.md §12.5): speeds in [0, V], directions within pi/2 of away from the
    obstacle, paths clear of the partners; the observation and "reached" follow the current p*."""
    from multihyrl import env as E
    from multihyrl.config import PAPER

    task = set_task(sets, 0, clutter=Clutter(max_partners=3), pursuit=Pursuit(fraction=1.0, max_speed=0.6))
    states = jax.jit(jax.vmap(task.initial_state))(jax.random.split(jax.random.PRNGKey(3), 800))
    drift, partners = np.asarray(states.drift), np.asarray(states.partners)
    speed = np.linalg.norm(drift, axis=1)
    moving = speed > 0
    assert speed.max() <= 0.6 + 1e-6 and 0.7 < moving.mean() < 1.0  # some paths are refused (partners)
    assert np.all(drift[moving, 0] >= -1e-6)  # the obstacle is at (-2, 0), p* at the origin: away is +x
    o3 = np.sqrt(2) * PAPER.w_bev / 2 + PAPER.obstacle_radius
    path = drift[:, None, :] * np.linspace(0, PAPER.horizon * PAPER.dt, 11)[None, :, None]  # (B, K, 2)
    gap = np.linalg.norm(path[:, :, None] - partners[:, None], axis=-1).min(axis=(1, 2))
    assert np.all(gap[moving] > o3)
    # mixing: about half of the episodes move at fraction 0.5 (a few refused)
    half = set_task(sets, 1, pursuit=Pursuit(fraction=0.5))
    drift_half = np.asarray(jax.jit(jax.vmap(half.initial_state))(jax.random.split(jax.random.PRNGKey(4), 800)).drift)
    assert 0.4 < (np.linalg.norm(drift_half, axis=1) > 0).mean() < 0.55
    # the observation is about p* at the state's time; standing on p*(t + dt) is "reached"
    one = jax.tree_util.tree_map(lambda x: x[0], states)
    one = type(one)(position=one.position, heading=one.heading, step=jnp.int32(40), partners=one.partners,
                    drift=jnp.array([0.5, 0.0]))
    here = setpoint_at(task.params.setpoint, one.drift, one.step, PAPER.dt)
    np.testing.assert_allclose(np.asarray(task.vectors(one)), np.asarray(E.error_vector(here, one.position,
                                                                                            one.heading)))
    on_next = type(one)(position=setpoint_at(task.params.setpoint, one.drift, one.step + 1, PAPER.dt),
                        heading=one.heading, step=one.step, partners=one.partners, drift=one.drift)
    _, _, terminated, _, info = task.transition(on_next, jnp.zeros(2))
    assert bool(terminated) and bool(info["reached"])
    with pytest.raises(ValueError):
        Pursuit(fraction=1.5)
    with pytest.raises(ValueError):
        set_task(sets, 0, set_barrier="outside", pursuit=Pursuit(fraction=0.5))


def test_sway_moves_the_focused_obstacle_across_the_line_to_the_setpoint(sets):
    """A swaying obstacle (docs/METHOD.md §12.8): at its canonical place at t = 0, amplitudes in [0, A],
    directions within pi/4 of the normal to the obstacle-p* line, paths (O3)-clear of p* and the partners,
    speed at most A omega; collisions follow its current place."""
    from multihyrl.config import PAPER

    sway = Sway(fraction=1.0, max_amplitude=0.8)
    task = set_task(sets, 0, clutter=Clutter(max_partners=3), sway=sway)
    states = jax.jit(jax.vmap(task.initial_state))(jax.random.split(jax.random.PRNGKey(5), 800))
    amplitude, phase, partners = (np.asarray(x) for x in (states.sway_amplitude, states.sway_phase, states.partners))
    size = np.linalg.norm(amplitude, axis=1)
    swaying = size > 0
    assert size.max() <= 0.8 + 1e-6 and 0.5 < swaying.mean() < 0.95  # some paths are refused
    # the obstacle is at (-2, 0), p* at the origin: across the line is +-y, so |a_y| >= |a_x| within pi/4
    assert np.all(np.abs(amplitude[swaying, 1]) >= np.abs(amplitude[swaying, 0]) - 1e-6)
    obstacle = jnp.array([-2.0, 0.0])
    times = np.linspace(0.0, PAPER.horizon * PAPER.dt, 201)
    path = np.asarray(jax.vmap(lambda a, f: swayed_centre(obstacle, a, f, jnp.asarray(times), sway))(
        jnp.asarray(amplitude), jnp.asarray(phase)))  # (B, K, 2)
    np.testing.assert_array_equal(path[:, 0], np.broadcast_to(np.asarray(obstacle), (800, 2)))
    o3 = np.sqrt(2) * PAPER.w_bev / 2 + PAPER.obstacle_radius
    assert np.all(np.linalg.norm(path[swaying], axis=-1) > o3 - 1e-3)  # p* (fixed here) stays (O3)-clear
    gap = np.linalg.norm(path[:, :, None] - partners[:, None], axis=-1).min(axis=(1, 2))
    assert np.all(gap[swaying] > o3 + PAPER.obstacle_radius - 1e-3)
    speed = np.linalg.norm(np.diff(path, axis=1), axis=-1) / np.diff(times)
    assert speed.max() <= 0.8 * sway.omega + 1e-3 and speed.max() > 0.5 * 0.8 * sway.omega
    # a vehicle standing where the obstacle will be after the hold collides; at its old place it does not
    j = int(np.argmax(size))
    one = jax.tree_util.tree_map(lambda x: x[j], states)
    k = int(np.argmax(np.linalg.norm(path[j] - np.asarray(obstacle), axis=-1)))
    later = path[j, k]
    assert np.linalg.norm(later - np.asarray(obstacle)) > 2 * PAPER.obstacle_radius
    at = lambda p: dataclasses.replace(one, position=jnp.asarray(p, jnp.float32), step=jnp.int32(k - 1))  # noqa: E731
    assert bool(task.transition(at(later), jnp.zeros(2))[4]["collision"])
    assert not bool(task.transition(at(obstacle), jnp.zeros(2))[4]["collision"])
    # mixing: with the same draws, fraction 0.5 sways about half of the episodes that fraction 1 sways, and no other
    parked = jnp.full((3, 2), 1.0e3)
    draw = lambda f: jax.vmap(lambda key: sample_sway(key, dataclasses.replace(sway, fraction=f), obstacle,  # noqa: E731
                                                      jnp.zeros(2), jnp.zeros(2), parked, PAPER.obstacle_radius)[0])
    keys = jax.random.split(jax.random.PRNGKey(6), 800)
    every, half = (np.linalg.norm(np.asarray(draw(f)(keys)), axis=1) > 0 for f in (1.0, 0.5))
    assert np.all(every[half]) and 0.4 * every.sum() < half.sum() < 0.6 * every.sum()
    with pytest.raises(ValueError):
        Sway(fraction=1.5)
    with pytest.raises(ValueError):
        Sway(max_amplitude=-1.0)
    with pytest.raises(ValueError):
        set_task(sets, 0, set_barrier="outside", sway=Sway(fraction=0.5))


def test_the_set_barrier_of_a_swayed_obstacle_is_the_canonical_one_turned_with_it(sets):
    """h^trans (eqs. 27-30) is a rotation about p* here: an obstacle swayed to the canonical one turned
    by alpha about p* gives, for a vehicle turned with it, the static task's reward."""
    alpha, k = 0.4, 30
    sway = Sway(fraction=1.0)
    turn = lambda v: jnp.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]],  # noqa: E731
                               jnp.float32) @ jnp.asarray(v, jnp.float32)
    obstacle = jnp.array([-2.0, 0.0])
    s = float(jnp.sin(sway.omega * (k + 1) * 0.05))
    amplitude = (turn(obstacle) - obstacle) / s  # with phase 0, c((k + 1) dt) is the turned obstacle
    swaying, static = set_task(sets, 0, sway=sway), set_task(sets, 0)
    for position, heading in (((-3.0, 0.6), 0.3), ((-2.0, 1.2), -0.2), ((-1.4, 0.3), 2.5)):
        base = static.initial_state(jax.random.PRNGKey(0))
        plain = dataclasses.replace(base, position=jnp.asarray(position, jnp.float32), heading=jnp.float32(heading),
                                    step=jnp.int32(k))
        moved = swaying.initial_state(jax.random.PRNGKey(0))
        moved = dataclasses.replace(moved, position=turn(position), heading=jnp.float32(heading + alpha),
                                    step=jnp.int32(k), sway_amplitude=amplitude, sway_phase=jnp.float32(0.0))
        action = jnp.array([0.7, 0.3])
        expected, got = static.transition(plain, action)[1], swaying.transition(moved, action)[1]
        assert float(got) == pytest.approx(float(expected), rel=1e-4, abs=1e-6)


def test_moving_set_clearance_is_the_set_about_the_current_setpoint(sets):
    """At the canonical p* it is `set_clearance`; with p* moved, it is the canonical clearance of the
    h^trans image, scaled back to the world (eqs. 27-30)."""
    layout = layouts.load("canonical")
    obstacle = jnp.array([-2.0, 0.0])
    points = jax.random.uniform(jax.random.PRNGKey(0), (300, 2), minval=-5.0, maxval=5.0)
    fixed = jax.vmap(lambda p: set_clearance(sets, 0, p, layout))(points)
    same = jax.vmap(lambda p: moving_set_clearance(sets, 0, p, layout, obstacle, jnp.zeros(2), 0.0))(points)
    np.testing.assert_allclose(np.asarray(same), np.asarray(fixed), atol=1e-6)
    # p* moved 2 m away along +x: the picture scales by 2 about p* (obstacle 4 m from p*), so a point
    # twice as far from p* as a canonical one, on the same ray, has twice its set distance
    moved = jnp.array([2.0, 0.0])
    canonical_point = jnp.array([-2.0, 1.5])  # inside M^ext_0, above the obstacle
    world_point = moved + 2.0 * canonical_point
    far_obstacle = layouts.Layout(centres=[[-2.0, 0.0]], radii=0.5, setpoint=(2.0, 0.0))
    to_set = float(sets.distance_to_boundary(0, canonical_point))
    got = float(moving_set_clearance(sets, 0, world_point, far_obstacle, obstacle, moved, 0.0))
    obstacle_gap = float(np.linalg.norm(world_point - obstacle) - 0.5)
    assert got == pytest.approx(min(2.0 * to_set, obstacle_gap), rel=1e-5)


def test_clearance_is_zero_outside_the_set(sets):
    layout = layouts.load("canonical")
    inside_0, outside_0 = jnp.array([[-2.0, 2.0]]), jnp.array([[-2.0, -2.0]])
    assert float(set_clearance(sets, 0, inside_0[0], layout)) > 0
    assert float(set_clearance(sets, 0, outside_0[0], layout)) == 0.0
    assert float(set_clearance(sets, 1, outside_0[0], layout)) > 0
    # inside the set, the clearance is at most the distance to the obstacle's boundary
    near_obstacle = jnp.array([-2.0, 0.8])
    assert float(set_clearance(sets, 0, near_obstacle, layout)) <= 0.3 + 1e-5


def test_the_world_barrier_prices_the_worlds_edge_like_the_sets(sets):
    """docs/METHOD.md §12.6: with `world_barrier`, d <= the distance to the world's edge, and a step that
    ends outside the world costs what a step outside M^ext_q costs; without it, the edge is free."""
    from multihyrl import env as E

    layout = layouts.load("canonical")
    plain, walled = set_task(sets, 0), set_task(sets, 0, world_barrier=True)

    def step(task, x, y):
        state = E.EnvState(position=jnp.array([x, y]), heading=jnp.float32(0.0), step=jnp.int32(0))
        _, r, _, _, info = task.transition(state, jnp.zeros(2))  # u = 0: the vehicle stays put
        return float(r), bool(info["collision"])

    assert float(world_clearance(jnp.array([9.7, -3.0]))) == pytest.approx(0.3)
    assert float(world_clearance(jnp.array([-3.0, -10.5]))) == pytest.approx(-0.5)
    assert float(set_clearance(sets, 0, jnp.array([-2.0, 9.7]), layout)) > 0.3  # in M^ext_0, far from its boundary
    free, walled_near = step(plain, -2.0, 9.7)[0], step(walled, -2.0, 9.7)[0]
    assert walled_near < free  # 0.3 from the edge: the barrier acts
    assert step(plain, -2.0, 5.0) == step(walled, -2.0, 5.0)  # far from the edge: the paper's reward
    out_free, out_walled = step(plain, -2.0, 10.5), step(walled, -2.0, 10.5)
    outside_set = step(plain, -2.0, -2.0)  # in M^ext_1 \ M^ext_0: d = 0
    assert out_free[1] is False and out_walled[1] is True
    barrier_part = lambda r, task, x, y: r - float(E.reward_terms(  # noqa: E731
        E.error_vector(task.params.setpoint, jnp.array([x, y]), jnp.float32(0.0)), jnp.inf))
    assert barrier_part(out_walled[0], walled, -2.0, 10.5) == pytest.approx(
        barrier_part(outside_set[0], plain, -2.0, -2.0), rel=1e-5)


def test_the_outside_set_barrier_is_the_authors_reward(sets):
    """Inside M^ext_0 only the obstacle counts; just outside, the barrier of the clipped distance to
    the set plus 1 per second; far outside, the flat cost alone (the barrier is 0 beyond w_bev / 2)."""
    from multihyrl import env as E
    from multihyrl.config import PAPER
    from multihyrl.hybrid.sets import outside_distances

    task = set_task(sets, 0, set_barrier="outside")
    layout = layouts.load("canonical")
    grid = outside_distances(np.asarray(sets.labels), sets.partition, sets.distance_extent)[0]

    def reward_at(x, y):
        state = E.EnvState(position=jnp.array([x, y]), heading=jnp.float32(0.0), step=jnp.int32(0))
        nxt, r, *_ = task.transition(state, jnp.zeros(2))  # u = 0: the vehicle stays put
        return float(r), nxt

    front = jnp.array([-3.0, 0.0])  # in front of the obstacle, near the set's boundary
    assert bool(sets.in_canonical(0, front)) and set_clearance(sets, 0, front, layout) < E.boundary_distance(layout,
                                                                                                            front)
    inside, nxt = reward_at(-3.0, 0.0)
    plain = E.reward(layout, (0.0, 0.0), nxt.position, nxt.heading, 0.05, PAPER)
    assert inside == pytest.approx(float(plain), rel=1e-6)  # no barrier from the set inside it
    far, nxt = reward_at(-2.0, -3.5)  # deep in M^ext_1 \ M^ext_0
    assert float(sets._lookup(jnp.asarray(grid), sets.distance_extent, nxt.position)) > 1.0
    plain = E.reward(layout, (0.0, 0.0), nxt.position, nxt.heading, 0.05, PAPER)
    assert far == pytest.approx(float(plain) - PAPER.dt, rel=1e-5)
    with pytest.raises(ValueError, match="set_barrier"):
        set_task(sets, 0, set_barrier="nope")


TINY_HYBRID_RUN = ["train", "hybrid", "--mode", "1", "--steps", "512", "--set", "n_envs=2", "--set", "n_steps=128",
                   "--set", "n_epochs=1", "--no-progress", "--critical-start-fraction", "0.5", "--far-start-fraction",
                   "0.25", "--far-start-heading", "away", "--pursuit-fraction", "0.5", "--world-barrier",
                   "--obstacle-margin", "0.1", "--sway-fraction", "0.5", "--clutter", "2"]
"""Every option of `train hybrid` at once, 2 tiny updates: the two CLI tests below share its compiled update."""


def test_train_hybrid_cli_records_its_inputs(tmp_path):
    """A tiny `multihyrl train hybrid` run: starts from the normal agent, records the sets' hash."""
    import json

    from multihyrl.cli import main

    out = tmp_path / "pi1"
    args = [*TINY_HYBRID_RUN, "--out", str(out), "--snapshot-every", "1"]
    assert main(args) == 0
    info = json.loads((out / "agent.json").read_text())
    # --snapshot-every 1: the agent after each of the two updates; the last one is the final agent
    from multihyrl.learning.checkpoint import load_agent

    assert sorted(p.name for p in (out / "snapshots").glob("*.npz")) == ["agent-u00001.npz", "agent-u00002.npz"]
    final, snap = load_agent(out / "agent.npz")[0], load_agent(out / "snapshots" / "agent-u00002.npz")[0]
    first = load_agent(out / "snapshots" / "agent-u00001.npz")[0]
    assert all(np.array_equal(final[k], snap[k]) for k in final)
    assert not all(np.array_equal(final[k], first[k]) for k in final)
    shipped = json.loads((ROOT / "sets" / "sets.json").read_text())
    assert info["mode"] == 1 and info["sets_sha256"] == shipped["sha256"] and info["critical_start_fraction"] == 0.5
    assert info["init_from"] == "normal" and info["steps"] == 512 and info["far_start_fraction"] == 0.25
    assert info["far_start_heading"] == "away" and info["world_barrier"] is True and info["obstacle_margin"] == 0.1
    assert info["clutter"]["max_partners"] == 2
    assert info["pursuit"] == {"fraction": 0.5, "max_speed": 0.8, "world_margin": 1.0, "path_checks": 11}
    assert info["sway"] == {"fraction": 0.5, "max_amplitude": 1.0, "period": 12.0, "path_checks": 41}
    with pytest.raises(SystemExit) as exc:  # argparse: not a fraction
        main(args + ["--pursuit-fraction", "1.5"])
    assert exc.value.code == 2


def test_train_hybrid_from_scratch(tmp_path, capsys):
    """`--init none`: a fresh orthogonal init from --seed, recorded as such; not the normal agent. A layout
    other than the canonical one is refused."""
    import json

    from multihyrl.artifacts import agent_path
    from multihyrl.cli import main
    from multihyrl.learning.checkpoint import load_agent

    out = tmp_path / "pi1"
    assert main([*TINY_HYBRID_RUN, "--init", "none", "--seed", "3", "--out", str(out)]) == 0
    info = json.loads((out / "agent.json").read_text())
    assert info["init_from"] == "none" and info["init_sha256"] is None and info["seed"] == 3
    ours, _ = load_agent(out / "agent.npz")
    normal, _ = load_agent(agent_path("normal"))
    a, b = (np.ravel(x["mlp_extractor.policy_net.0.weight"]) for x in (ours, normal))
    assert abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)) < 0.2  # unrelated to the normal agent
    capsys.readouterr()
    assert main([*TINY_HYBRID_RUN, "--out", str(tmp_path / "no"), "--set", "layout=paper-8"]) != 0
    assert "canonical setting" in capsys.readouterr().err and not (tmp_path / "no").exists()


def test_clutter_partners_satisfy_o2_and_o3(sets):
    """docs/METHOD.md §12.3: 0..N partners per episode, each (O2) against the focused obstacle and
    the other partners, (O3) against p*; empty slots parked out of sight; starts valid in the
    cluttered layout; the default (no clutter) task is unchanged."""
    from multihyrl.hybrid.policies import PARKED, Clutter

    task = set_task(sets, 0, clutter=Clutter(max_partners=3))
    states = jax.jit(jax.vmap(task.initial_state))(jax.random.split(jax.random.PRNGKey(1), 3000))
    partners, pos = np.asarray(states.partners), np.asarray(states.position)
    used = partners[..., 0] < PARKED / 2
    counts = np.bincount(used.sum(axis=1), minlength=4)
    assert counts.shape == (4,) and np.all(counts > 500)  # about uniform on {0, 1, 2, 3}
    main_obstacle = np.array([-2.0, 0.0])
    centres = partners[used]
    assert np.all(np.linalg.norm(centres - main_obstacle, axis=1) > 2.9 - 1e-5)  # (O2), the focused one
    assert np.all(np.linalg.norm(centres - main_obstacle, axis=1) < 4.2 + 1e-5)
    assert np.all(np.linalg.norm(centres, axis=1) - 0.5 > np.sqrt(2))  # (O3): p* = (0, 0), w_bev = 2
    for row, mask in zip(partners, used):
        c = row[mask]
        d = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(len(c), 1)]
        assert np.all(d > 2.9 - 1e-5)  # (O2) between partners
    every = np.concatenate([np.broadcast_to(main_obstacle, (len(pos), 1, 2)), partners], axis=1)
    assert np.all(np.linalg.norm(every - pos[:, None], axis=-1) > 0.55)  # starts 1.1 r off every obstacle
    plain = jax.vmap(set_task(sets, 0).initial_state)(jax.random.split(jax.random.PRNGKey(1), 8))
    assert not hasattr(plain, "partners")
    with pytest.raises(ValueError, match="max_partners"):
        Clutter(max_partners=-1)


def test_clutter_partners_are_seen_and_touched(sets):
    """A partner shows in the image (the batch renderer agrees with the per-layout one) and is an
    obstacle of the transition: driving into it is a collision."""
    from multihyrl import env as E
    from multihyrl.hybrid.policies import PARKED, Clutter, ClutteredState, with_partners

    task = set_task(sets, 1, clutter=Clutter(max_partners=2))
    partners = jnp.array([[[-2.0, -3.2], [PARKED, PARKED]]])
    state = ClutteredState(position=jnp.array([[-2.0, -2.4]]), heading=jnp.array([-jnp.pi / 2]),
                           step=jnp.array([0], jnp.int32), partners=partners)
    images = np.asarray(task.images_batch_last(state))
    alone = np.asarray(set_task(sets, 1).images_batch_last(
        E.EnvState(position=state.position, heading=state.heading, step=state.step)))
    reference = np.asarray(E.render_image(with_partners(task.params.layout, partners[0]), state.position[0],
                                          state.heading[0]))
    assert np.array_equal(images[..., 0], reference) and images.sum() > alone.sum()
    nxt, _, _, _, info = jax.vmap(task.transition)(state, jnp.array([[1.0, 0.0]]))
    assert isinstance(nxt, ClutteredState) and np.array_equal(np.asarray(nxt.partners), np.asarray(partners))
    for _ in range(8):  # 0.4 m straight ahead into the partner (its boundary is 0.3 m away)
        nxt, _, _, _, info = jax.vmap(task.transition)(nxt, jnp.array([[1.0, 0.0]]))
    assert bool(info["collision"][0])


def test_the_obstacle_margin_prices_obstacles_as_if_they_were_larger(sets):
    """docs/METHOD.md §12.7: with `obstacle_margin` m the barrier's d is the set clearance of the layout
    with every radius grown by m; collisions keep the true radii; m = 0 is the paper's reward."""
    from multihyrl import env as E
    from multihyrl.hybrid.policies import inflated

    layout = layouts.load("canonical")
    centre, radius = np.asarray(layout.centres)[0], float(np.asarray(layout.radii)[0])
    plain, priced = set_task(sets, 0), set_task(sets, 0, obstacle_margin=0.1)
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = centre + (radius + 0.05) * np.stack([np.cos(angles), np.sin(angles)], -1)  # 5 cm from the obstacle
    deep = [p for p in ring if float(sets.distance_to_boundary(0, jnp.asarray(p, jnp.float32))) > 0.3]
    assert deep, "no point of the ring lies well inside M^ext_0"

    def step(task, p):
        state = E.EnvState(position=jnp.asarray(p, jnp.float32), heading=jnp.float32(0.0), step=jnp.int32(0))
        _, r, _, _, info = task.transition(state, jnp.zeros(2))  # u = 0: the vehicle stays put
        return float(r), bool(info["collision"])

    for p in deep[:4]:
        position = jnp.asarray(p, jnp.float32)
        errors = E.error_vector(plain.params.setpoint, position, jnp.float32(0.0))
        grown = set_clearance(sets, 0, position, inflated(layout, 0.1))
        assert float(grown) == pytest.approx(0.05 - 0.1, abs=1e-5)  # inside the grown obstacle
        (r_plain, hit_plain), (r_priced, hit_priced) = step(plain, p), step(priced, p)
        assert r_priced == pytest.approx(float(E.reward_terms(errors, grown)), rel=1e-6)
        assert r_priced < r_plain and not hit_plain and not hit_priced  # priced, not touched
    for p in ring[::8]:  # 1.5 from the obstacle: d >= 1 (no barrier) or the set's boundary, with m or without
        far = centre + (p - centre) * (radius + 1.5) / (radius + 0.05)
        assert step(plain, far) == step(priced, far)
    assert step(set_task(sets, 0, obstacle_margin=0.0), deep[0]) == step(plain, deep[0])
    with pytest.raises(ValueError, match="obstacle_margin"):
        set_task(sets, 0, obstacle_margin=-0.1)
