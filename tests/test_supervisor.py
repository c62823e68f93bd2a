"""The jump map of Sec. 4.5 (eqs. 10-13) on constructed sets, and the supervisor on real ones."""

import jax
import jax.numpy as jnp
import numpy as np

from multihyrl import layouts
from multihyrl.artifacts import ROOT
from multihyrl.hybrid.sets import load
from multihyrl.hybrid.supervisor import jump_map

KEY = jax.random.PRNGKey(0)


def members(*rows):
    """rows: for q = 0 and q = 1, the obstacles (0-based) whose M^ext_{q,l} contain p."""
    m = np.zeros((2, 4), bool)
    for q, ls in enumerate(rows):
        m[q, list(ls)] = True
    return jnp.asarray(m)


def test_flow_when_in_own_set():
    # p1 of Sec. 4.5: in M_{0,1} (index 0 here), q = 0, lambda = 1: no jump
    q, lam = jump_map(members([0], []), jnp.int32(0), jnp.int32(0), KEY)
    assert (int(q), int(lam)) == (0, 0)


def test_hysteresis_jump_of_q():
    # p1 with q = 1: x in D^hyst_{0,1,lambda} = M_{0,l} \ M_{1,l}: q jumps to 0
    q, lam = jump_map(members([0], []), jnp.int32(1), jnp.int32(0), KEY)
    assert (int(q), int(lam)) == (0, 0)
    # in the overlap both q are kept (hysteresis)
    for q0 in (0, 1):
        q, _ = jump_map(members([0], [0]), jnp.int32(q0), jnp.int32(0), KEY)
        assert int(q) == q0


def test_eq37_tests_q_against_the_current_lambda():
    """Leaving cell 0 for cell 1 where q = 0 does not fit: eq. 11 re-picks q for the new focus at
    once; App. B.4's eq. 37 computes q+ from the pre-jump state (lambda = 0, not a member: no
    hysteresis jump), and fixes q at the next sample."""
    m = members([], [1])  # only in M_{1,1}
    assert tuple(map(int, jump_map(m, jnp.int32(0), jnp.int32(0), KEY, "eq11"))) == (1, 1)
    q, lam = jump_map(m, jnp.int32(0), jnp.int32(0), KEY, "eq37")
    assert (int(q), int(lam)) == (0, 1)
    assert tuple(map(int, jump_map(m, q, lam, KEY, "eq37"))) == (1, 1)
    # where lambda stays, the two agree
    for q0 in (0, 1):
        for m in (members([0], []), members([], [0]), members([0], [0])):
            assert [int(v) for v in jump_map(m, jnp.int32(q0), jnp.int32(0), KEY, "eq11")] == \
                   [int(v) for v in jump_map(m, jnp.int32(q0), jnp.int32(0), KEY, "eq37")]


def test_focus_jump_of_lambda():
    # p1 with lambda = 3: not in D^fcs_3, so lambda jumps to the only admissible obstacle
    q, lam = jump_map(members([0], []), jnp.int32(0), jnp.int32(2), KEY)
    assert (int(q), int(lam)) == (0, 0)
    # p2 of Sec. 4.5: in every set of obstacles 2, 3, 4 (indices 1-3); lambda = 1 must move, uniformly
    picks = [int(jump_map(members([1, 2, 3], [1, 2, 3]), jnp.int32(0), jnp.int32(0), k)[1])
             for k in jax.random.split(KEY, 300)]
    counts = np.bincount(picks, minlength=4)
    assert counts[0] == 0 and all(80 < c < 120 for c in counts[1:])
    # lambda stays while p is in its focus set, even if other cells contain p too
    _, lam = jump_map(members([1, 2], [2]), jnp.int32(0), jnp.int32(2), KEY)
    assert int(lam) == 2


def test_one_jump_lands_in_the_flow_set():
    rng = np.random.default_rng(0)
    for _ in range(200):
        m = rng.uniform(size=(2, 4)) < 0.4
        if not m.any():
            continue
        q0, l0 = jnp.int32(rng.integers(2)), jnp.int32(rng.integers(4))
        q, lam = jump_map(jnp.asarray(m), q0, l0, KEY)
        assert m[int(q), int(lam)]  # in C after one application of G: no further jump (no Zeno)
        q2, lam2 = jump_map(jnp.asarray(m), q, lam, KEY)
        assert (int(q2), int(lam2)) == (int(q), int(lam))


def test_q_is_robust_to_noise_smaller_than_the_overlap():
    """Authors' sets, canonical setting: at points on the centre line in front of the obstacle,
    perceived positions jumping by +-0.14 in y (square wave eps_p = 0.1) never flip q."""
    sets = load(ROOT / "authors" / "sets.npz")
    layout = layouts.load("canonical")
    for x in (-4.5, -4.0, -3.5):
        for q0 in (0, 1):
            q, lam = jnp.int32(q0), jnp.int32(0)
            for k in range(40):
                m = 0.1 if k % 2 else -0.1
                p = jnp.array([x + m, -m], jnp.float32)
                q, lam = jump_map(sets.members(layout, jnp.zeros(2), p), q, lam, KEY)
                assert int(q) == q0, (x, q0, k)


def test_lambda_changes_only_on_leaving_the_focused_cell():
    sets = load(ROOT / "authors" / "sets.npz")
    layout = layouts.load("paper-8")
    # a straight path from near obstacle 7 (-4.5, 0) towards p*, then on past obstacle 5 (4.5, 0)
    path = np.stack([np.linspace(-7, 7, 400), np.full(400, 0.6)], 1).astype(np.float32)
    q, lam = jnp.int32(0), jnp.int32(6)
    for p in path:
        m = sets.members(layout, jnp.zeros(2), jnp.asarray(p))
        q_new, lam_new = jump_map(m, q, lam, KEY)
        if int(lam_new) != int(lam):
            assert not bool(m[0, lam] | m[1, lam])  # left D^fcs_lambda
        q, lam = q_new, lam_new


def test_held_heading_error_keeps_the_side_across_the_wrap():
    """§10.1: a true e_theta of pi - 0.1 under heading noise of +-0.3 is measured on both sides of
    the wrap; with turn_band 0.5 the policy sees one side only, and the side follows the
    measured sign again outside the band or within the gate of p*."""
    from multihyrl.env.dynamics import wrap_angle
    from multihyrl.hybrid.supervisor import TURN_GATE, held_heading_error

    zero = jnp.int32(0)
    true = np.pi - 0.1
    measured = np.asarray(wrap_angle(jnp.asarray([true + (0.3 if k % 2 else -0.3) for k in range(8)])))
    assert (measured > 0).any() and (measured < 0).any()  # the flip the band removes
    side, against, seen = zero, zero, []
    for e in measured:
        vector, side, against = held_heading_error(jnp.asarray([5.0, e], jnp.float32), side, against, 0.5)
        seen.append(float(vector[1]))
    assert all(s > 0 for s in seen) and int(side) == 1
    assert seen[0] == np.float32(measured[0])  # the first sample picks the side it measures
    # outside the band the measured value passes and sets the side
    vector, side, _ = held_heading_error(jnp.asarray([5.0, -1.0], jnp.float32), jnp.int32(1), zero, 0.5)
    assert float(vector[1]) == -1.0 and int(side) == -1
    # inside the band, a measurement on the other side becomes side * pi
    vector, side, _ = held_heading_error(jnp.asarray([5.0, 3.0], jnp.float32), jnp.int32(-1), zero, 0.5)
    assert float(vector[1]) == np.float32(-np.pi) and int(side) == -1
    # within the gate of p* nothing is held
    vector, side, _ = held_heading_error(jnp.asarray([TURN_GATE / 2, 3.0], jnp.float32), jnp.int32(-1), zero, 0.5)
    assert float(vector[1]) == 3.0 and int(side) == 1


def test_a_held_side_gives_way_to_a_crossing_that_stays():
    """§10.1: a vehicle that itself carries e_theta across the wrap (the reading stays on the
    other side) gets the measured side back after TURN_SETTLE samples; a reading that flips
    back before then (chatter) never moves the side."""
    from multihyrl.hybrid.supervisor import TURN_SETTLE, held_heading_error

    side, against = jnp.int32(1), jnp.int32(0)
    for k in range(TURN_SETTLE):
        vector, side, against = held_heading_error(jnp.asarray([5.0, -3.0], jnp.float32), side, against, 0.5)
        assert int(side) == (1 if k < TURN_SETTLE - 1 else -1)
    assert float(vector[1]) == np.float32(-3.0) and int(against) == 0
    side, against = jnp.int32(1), jnp.int32(0)
    for k in range(4 * TURN_SETTLE):  # the other side for TURN_SETTLE - 1 samples, then back, again and again
        e = -3.0 if k % TURN_SETTLE else 3.0
        vector, side, against = held_heading_error(jnp.asarray([5.0, e], jnp.float32), side, against, 0.5)
        assert int(side) == 1 and float(vector[1]) > 0


def test_a_new_set_point_forgets_the_held_side():
    """§10.1: a side held for one p* is not kept for the next. The controller holds a side s with p*
    ahead, then p* jumps behind the vehicle so that e_theta reads inside the band on the other
    side: without the reset the band would hand pi_q s pi (the old side); with it the measured sign
    is used. Motion and noise (a change of p - p* within SETPOINT_JUMP) keep the side. The band is
    the package default (Rule 11)."""
    from multihyrl.agents import make_controller
    from multihyrl.config import EVAL
    from multihyrl.hybrid.supervisor import SETPOINT_JUMP, TURN_BAND, new_setpoint
    from multihyrl.sim.simulate import perceive

    assert make_controller("hybrid").turn_band == TURN_BAND == 0.5
    assert make_controller("hybrid:turn_band=0").turn_band == 0.0

    a, b = jnp.asarray([[0.0, 0.0]]), jnp.asarray([[0.3, -0.4]])
    assert not bool(new_setpoint(b, a)[0]) and bool(new_setpoint(b * 2 * SETPOINT_JUMP / 0.5, a)[0])
    layout = layouts.load("paper-4")
    band = make_controller("hybrid:turn_band=0.5")
    position, heading = jnp.asarray([[-6.0, 0.0]], jnp.float32), jnp.asarray([0.0], jnp.float32)
    ahead = jnp.asarray([2.0, 0.0], jnp.float32)  # e_theta = 0, then a small positive error
    logic = band.init(KEY[None], position, heading, layout, ahead)
    for th in (0.0, 0.2):
        heading = jnp.asarray([th], jnp.float32)
        obs = perceive(layout, ahead, position, heading, 0.0, EVAL)
        _, logic = band.act(logic, obs, position, heading, 0.0, layout, ahead)
    held = int(logic.side[0])
    assert held in (-1, 1)
    # p* now behind, on the side that reads e_theta of the other sign, inside the band
    angle = np.pi - 0.2 if held < 0 else -(np.pi - 0.2)
    behind = position[0] + 5.0 * jnp.asarray([np.cos(0.2 + angle), np.sin(0.2 + angle)], jnp.float32)
    obs = perceive(layout, behind, position, heading, 0.0, EVAL)
    assert np.sign(float(obs.vector[0, 1])) == -held and abs(float(obs.vector[0, 1])) > np.pi - 0.5
    _, after = band.act(logic, obs, position, heading, 0.0, layout, behind)
    assert int(after.side[0]) == -held and int(after.turn_holds[0]) == int(logic.turn_holds[0])
    # the same reading without the jump (p - p* unchanged from the last sample) keeps the side
    _, kept = band.act(after._replace(side=jnp.asarray([held], jnp.int32)), obs, position, heading, 0.0, layout,
                       behind)
    assert int(kept.side[0]) == held and int(kept.turn_holds[0]) == int(after.turn_holds[0]) + 1


def test_capped_distance_saturates_e_p_only_beyond_the_cap():
    """§10.2: e_p above the cap reads as the cap, e_theta untouched; at or below it, and with the
    cap off (0), the vector is unchanged."""
    from multihyrl.hybrid.supervisor import capped_distance

    v = jnp.asarray([[9.0, 3.0], [6.0, -1.0], [2.5, 0.2]], jnp.float32)
    expected = np.float32([[6.0, 3.0], [6.0, -1.0], [2.5, 0.2]])
    np.testing.assert_array_equal(np.asarray(capped_distance(v, 6.0)), expected)
    assert capped_distance(v, 0.0) is v


def test_the_cap_changes_the_policies_input_and_nothing_within_it():
    """A MultiHyRL agent with `e_p_cap` acts as without it while p* is nearer than the cap, and as
    from the cap's distance (the same direction) when p* is farther."""
    from multihyrl.agents import make_controller
    from multihyrl.config import EVAL
    from multihyrl.sim.simulate import perceive

    layout = layouts.load("paper-4")
    plain = make_controller("hybrid:e_p_cap=0")
    capped = make_controller("hybrid")  # the default caps e_p at 6 m
    assert capped.e_p_cap == 6.0 and plain.e_p_cap == 0.0
    setpoint = jnp.zeros(2, jnp.float32)
    heading = jnp.asarray([0.3, 2.0, -2.5], jnp.float32)
    keys = jax.random.split(KEY, 3)

    def actions(ctrl, position):
        logic = ctrl.init(keys, position, heading, layout, setpoint)
        obs = perceive(layout, setpoint, position, heading, 0.0, EVAL)
        return np.asarray(ctrl.act(logic, obs, position, heading, 0.0, layout, setpoint)[0])

    near = jnp.asarray([[-5.0, 1.0], [3.0, -4.0], [0.5, 5.5]], jnp.float32)  # all within 6 m of p*
    np.testing.assert_array_equal(actions(capped, near), actions(plain, near))
    far = near * 1.5  # beyond 6 m: the policies see e_p = 6
    obs = perceive(layout, setpoint, far, heading, 0.0, EVAL)
    assert float(obs.vector[:, 0].min()) > 6.0
    cap_input = obs._replace(vector=obs.vector.at[:, 0].set(6.0))
    logic = plain.init(keys, far, heading, layout, setpoint)
    expected = np.asarray(plain.act(logic, cap_input, far, heading, 0.0, layout, setpoint)[0])
    np.testing.assert_array_equal(actions(capped, far), expected)
    assert not np.array_equal(actions(plain, far), expected)
