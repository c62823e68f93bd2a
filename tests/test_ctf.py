"""Capture the flag (App. C.3, `multihyrl.ctf`): each rule on a hand-built state, the other player
in the image, the set-point frame of the controllers, and a short game end to end."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import ctf, layouts
from multihyrl.env import render_image

CFG = ctf.CTFConfig()


def game(position=None, flag=(False, False), swap=False, eps=(0.0, 0.0), phase=0):
    """One hand-built game (B = 1): red at (-5, 0), blue at (5, 0) unless placed elsewhere."""
    match = ctf.match_of(CFG, np.array([swap]), np.array([eps]), np.array([phase]))
    state = ctf.new_game(match, jax.random.PRNGKey(0)[None])
    if position is not None:
        state = state._replace(position=jnp.asarray([position], jnp.float32))
    flag = jnp.asarray([flag])
    return state._replace(flag=flag, setpoint=ctf.set_points(flag, state.position, match.bases)), match


def test_field_is_the_ctf_layout():
    library = layouts.load("ctf")
    np.testing.assert_allclose(np.sort(library.centres, axis=0), np.sort(np.asarray(CFG.obstacles), axis=0))
    np.testing.assert_allclose(library.radii, CFG.obstacle_radius)
    assert CFG.n_samples == 5000 and CFG.max_visible == 2


def test_start_at_bases_facing_each_other_and_set_points_are_the_opposing_flags():
    state, match = game()
    np.testing.assert_allclose(state.position[0], [[-5, 0], [5, 0]])
    np.testing.assert_allclose(state.heading[0], [0.0, np.pi], atol=1e-6)
    np.testing.assert_allclose(state.setpoint[0], [[5, 0], [-5, 0]])
    swapped, match = game(swap=True)
    np.testing.assert_allclose(match.bases[0], [[5, 0], [-5, 0]])
    np.testing.assert_allclose(swapped.setpoint[0], [[-5, 0], [5, 0]])


def test_grab_sets_the_carrier_home_and_the_chaser_on_the_carrier():
    state, match = game(position=[[4.7, 0.2], [0.0, 3.0]])
    out = ctf.apply_rules(state, match, CFG, 1)
    assert out.flag[0].tolist() == [True, False] and out.grabs[0].tolist() == [1, 0]
    np.testing.assert_allclose(out.setpoint[0, 0], [-5, 0])  # red: its own base
    np.testing.assert_allclose(out.setpoint[0, 1], [4.7, 0.2])  # blue: chases red
    # no second grab while a flag is held, and the chaser cannot grab
    again = ctf.apply_rules(out._replace(position=jnp.asarray([[[4.6, 0.0], [-5.2, 0.0]]])), match, CFG, 2)
    assert again.flag[0].tolist() == [True, False] and again.grabs[0].tolist() == [1, 0]


def test_the_chasers_set_point_follows_the_carrier():
    state, match = game(position=[[1.0, 1.0], [3.0, -1.0]], flag=(True, False))
    for p in ([1.0, 1.0], [0.5, 1.7], [-2.0, 0.3]):
        state = ctf.apply_rules(state._replace(position=state.position.at[0, 0].set(jnp.asarray(p))), match, CFG, 3)
        np.testing.assert_allclose(state.setpoint[0, 1], p)
        np.testing.assert_allclose(state.setpoint[0, 0], [-5, 0])


def test_grab_tie_goes_to_the_nearer_then_to_a_coin():
    state, match = game(position=[[4.8, 0.0], [-4.6, 0.0]])
    out = ctf.grab(state, match, CFG, jnp.asarray([False]))
    assert out.flag[0].tolist() == [True, False]
    state, match = game(position=[[4.7, 0.0], [-4.7, 0.0]])
    assert ctf.grab(state, match, CFG, jnp.asarray([True])).flag[0].tolist() == [True, False]
    assert ctf.grab(state, match, CFG, jnp.asarray([False])).flag[0].tolist() == [False, True]


def test_tag_resets_the_carrier_and_returns_the_flag():
    state, match = game(position=[[1.0, 1.0], [1.3, 1.3]], flag=(True, False))
    out = ctf.apply_rules(state, match, CFG, 5)
    np.testing.assert_allclose(out.position[0, 0], [-5, 0])  # the carrier is back at its base
    np.testing.assert_allclose(out.position[0, 1], [1.3, 1.3])  # the chaser stays
    assert out.flag[0].tolist() == [False, False]
    assert out.tags[0].tolist() == [0, 1] and out.tagged[0].tolist() == [1, 0] and out.head_on[0].sum() == 0
    np.testing.assert_allclose(out.setpoint[0], [[5, 0], [-5, 0]])  # both after the opposing flags again
    # farther than tag_radius: nothing happens
    far, match = game(position=[[1.0, 1.0], [1.0, 1.6]], flag=(True, False))
    assert ctf.apply_rules(far, match, CFG, 5).flag[0].tolist() == [True, False]


def test_score_counts_a_point_and_returns_the_flag():
    state, match = game(position=[[-4.6, 0.1], [2.0, 2.0]], flag=(True, False))
    out = ctf.apply_rules(state, match, CFG, 7)
    assert out.score[0].tolist() == [1, 0] and out.flag[0].tolist() == [False, False]
    np.testing.assert_allclose(out.position[0, 0], [-4.6, 0.1])  # the scorer is not moved
    np.testing.assert_allclose(out.setpoint[0], [[5, 0], [-5, 0]])
    # swapped bases: red's home is (5, 0)
    state, match = game(position=[[4.8, 0.0], [0.0, 3.0]], flag=(True, False), swap=True)
    assert ctf.apply_rules(state, match, CFG, 7).score[0].tolist() == [1, 0]


def test_head_on_meeting_without_a_flag_resets_both():
    state, match = game(position=[[-1.0, 1.5], [-0.6, 1.3]])
    out = ctf.apply_rules(state, match, CFG, 9)
    np.testing.assert_allclose(out.position[0], [[-5, 0], [5, 0]])
    np.testing.assert_allclose(out.heading[0], [0.0, np.pi], atol=1e-6)
    assert out.head_on[0].tolist() == [1, 1] and out.tags[0].sum() == 0 and out.tagged[0].sum() == 0


def test_leaving_the_world_stops_the_player_and_resets_it_with_the_flag_returned():
    state, match = game(position=[[-9.98, 0.0], [3.0, 0.0]], flag=(True, False))
    heading = jnp.asarray([[np.pi, 0.0]], jnp.float32)  # red drives out through x = -10
    action = jnp.asarray([[[1.0, 0.0], [0.0, 0.0]]], jnp.float32)
    p, th, hit, left = ctf.hold(state.position, heading, action, CFG)
    assert left[0].tolist() == [True, False] and not hit.any()
    np.testing.assert_allclose(p[0, 0], [-10.0, 0.0], atol=1e-5)  # stopped at the crossing
    out = ctf.apply_rules(state._replace(position=p, heading=th, hit=hit, left=left), match, CFG, 11)
    np.testing.assert_allclose(out.position[0, 0], [-5, 0])
    assert out.left_world[0].tolist() == [1, 0] and out.flag[0].tolist() == [False, False]
    assert not out.left.any()


def test_touching_an_obstacle_resets_the_player():
    state, match = game(position=[[-0.53, 0.0], [3.0, 0.0]])
    action = jnp.asarray([[[1.0, 0.0], [1.0, 0.0]]], jnp.float32)  # red drives into the obstacle at (0, 0)
    p, th, hit, left = ctf.hold(state.position, state.heading, action, CFG)
    assert hit[0].tolist() == [True, False] and not left.any()
    np.testing.assert_allclose(p[0, 0], [-0.5, 0.0], atol=1e-5)
    np.testing.assert_allclose(p[0, 1], [3.0 - CFG.dt, 0.0], atol=1e-5)  # blue drives on, towards -x
    out = ctf.apply_rules(state._replace(position=p, heading=th, hit=hit, left=left), match, CFG, 13)
    np.testing.assert_allclose(out.position[0, 0], [-5, 0])
    assert out.obstacle_contact[0].tolist() == [1, 0]


def test_the_other_player_is_a_small_obstacle_in_the_image_unless_chased():
    # red at (-3, 0) facing +x, blue 0.6 ahead: a disc of radius 0.1 in red's image
    state, _ = game(position=[[-3.0, 0.0], [-2.4, 0.0]])
    centres = ctf.obstacle_centres(state.position, state.flag, CFG)
    image = np.asarray(render_image(ctf.player_layout(centres[0, 0], CFG), np.array([-3.0, 0.0]), 0.0))
    px = np.asarray(CFG.env.pixel_coordinates)
    xs, ys = np.meshgrid(px, px)  # columns = body x (ahead), rows = body y
    expected = (xs - 0.6) ** 2 + ys**2 < CFG.other_radius**2
    assert image.sum() > 0 and np.array_equal(image.astype(bool), expected)
    # while red chases blue (blue carries red's flag) blue is red's set point, not an obstacle
    chased, _ = game(position=[[-3.0, 0.0], [-2.4, 0.0]], flag=(False, True))
    centres = ctf.obstacle_centres(chased.position, chased.flag, CFG)
    image = np.asarray(render_image(ctf.player_layout(centres[0, 0], CFG), np.array([-3.0, 0.0]), 0.0))
    assert image.sum() == 0
    np.testing.assert_allclose(centres[0, 0, -1], CFG.hidden_at)
    # blue, the carrier, still sees red
    np.testing.assert_allclose(centres[0, 1, -1], [-3.0, 0.0])


def test_images_are_the_renderers():
    from multihyrl.env import render_image_batch_last, render_image_batch_last_in_scan

    rng = np.random.default_rng(1)
    position = jnp.asarray(rng.uniform(-4, 4, (5, 2)), jnp.float32)
    heading = jnp.asarray(rng.uniform(-np.pi, np.pi, 5), jnp.float32)
    other = position + jnp.asarray(rng.uniform(-0.8, 0.8, (5, 2)), jnp.float32)
    field_ = jnp.broadcast_to(jnp.asarray(CFG.obstacles, jnp.float32), (5, len(CFG.obstacles), 2))
    layout = ctf.player_layout(jnp.concatenate([field_, other[:, None]], axis=1), CFG)
    ours = jax.jit(lambda p, h, t: render_image_batch_last_in_scan(layout, p, h, t, CFG.env))(position, heading, 0.0)
    assert float(ours.sum()) > 0
    np.testing.assert_array_equal(ours, render_image_batch_last(layout, position, heading, 0.0, CFG.env))


def test_noise_is_one_square_wave_for_both_players_and_noiseless_at_sample_0():
    _, match = game(eps=(0.2, 0.1))
    dp0, dth0 = ctf.noise(0, match)
    assert float(jnp.abs(dp0).sum() + jnp.abs(dth0).sum()) == 0
    dp1, dth1 = ctf.noise(1, match)
    np.testing.assert_allclose(dp1[0], [-0.2, 0.2])
    np.testing.assert_allclose(dth1[0], -0.1)
    _, flipped = game(eps=(0.2, 0.1), phase=1)
    np.testing.assert_allclose(ctf.noise(1, flipped)[0][0], [0.2, -0.2])
    np.testing.assert_allclose(ctf.noise(2, flipped)[0][0], [-0.2, 0.2])


@pytest.fixture(scope="module")
def hybrid():
    from multihyrl.agents import make_controller

    return make_controller("hybrid")


def test_decisions_in_the_set_point_frame_equal_a_per_game_call_in_world_coordinates(hybrid):
    """The batched call (each game shifted to its own p*) against Controller.act per game."""
    n = 8
    position = jnp.asarray([[-2.6, 1.9]] * n, jnp.float32)  # nearest: the other player, obstacle N
    centres = jnp.broadcast_to(jnp.asarray(CFG.obstacles + ((-2.4, 2.0),), jnp.float32), (n, 6, 2))
    logic = ctf.init_logic(hybrid, ctf.game_keys(3, n), position, jnp.zeros(n), centres,
                           jnp.asarray([[5.0, 0.0]] * n), CFG)
    # MultiHyRL's partition and sets include the other player: next to it, it is the focused obstacle
    assert logic.lam.tolist() == [len(CFG.obstacles)] * n
    # actions within 1e-4, identical q, lambda, switch counts and keys, on random states
    assert ctf.frame_invariant(hybrid, CFG, n=n)


def test_a_controller_that_reads_world_coordinates_is_caught():
    from multihyrl.sim import NoLogic

    class EastWest:
        """Steers by the sign of the absolute x coordinate: not set-point-frame invariant."""

        name = "east-west"

        def init(self, keys, position, heading, layout, setpoint):
            return NoLogic()

        def act(self, logic, obs, position, heading, t, layout, setpoint):
            return jnp.stack([jnp.ones_like(heading), jnp.sign(position[:, 0])], axis=-1), logic

        def summary(self, logic):
            return {}

    jax.tree_util.register_pytree_node(EastWest, lambda c: ((), None), lambda _, __: EastWest())
    assert not ctf.frame_invariant(EastWest(), CFG)


def test_a_short_game_runs_and_counts_consistently():
    from multihyrl.agents import make_controller

    normal = make_controller("normal")
    cfg = ctf.CTFConfig(seconds=3.0)
    n = 2
    final, trace = ctf.play_jit(normal, normal, cfg, jnp.asarray([[0.2, 0.0]] * n), ctf.game_keys(0, n),
                                jnp.asarray([False, True]), jnp.zeros(n, jnp.int32))
    assert trace.position.shape == (cfg.n_samples, 2, 2)
    np.testing.assert_allclose(trace.position[0], [[-5, 0], [5, 0]])
    # both drive towards the opposing base along y = 0 at first
    assert float(trace.position[20, 0, 0]) > -5 + 0.3 and float(trace.position[20, 1, 0]) < 5 - 0.3
    assert int(final.tags.sum()) == int(final.tagged.sum())
    assert int(final.score.sum()) <= int(final.grabs.sum())


def test_summary_of_a_tournament():
    def rec(r, b, swapped):
        player = lambda s: {"score": s, "grabs": s + 1, "tags": 0,  # noqa: E731
                            "resets": {c: 0 for c in ctf.RESET_CAUSES}}
        return {"game": 0, "swapped": swapped, "phase": 0, "red": player(r), "blue": player(b)}

    records = [rec(0, 2, False), rec(1, 1, False), rec(2, 1, True), rec(0, 3, True)]
    row = ctf.summarise(records, (0.2, 0.0), "normal", "hybrid")
    assert (row["blue_wins"], row["draws"], row["red_wins"]) == (2, 1, 1)
    assert row["diff"] == pytest.approx(1.0) and row["diff_lo"] < 1.0 < row["diff_hi"]
    assert row["diff_unswapped"] == pytest.approx(1.0) and row["diff_swapped"] == pytest.approx(1.0)
    assert row["red_grabs"] == pytest.approx(1.75)
    m, lo, hi = ctf.mean_interval([1.0])
    assert m == 1.0 and lo is None and hi is None


def test_frame_titles_name_a_long_agent_spec_by_its_colour():
    """A frame's title holds the score between the players' names; an agent spec too long for a
    frame (`hybrid:pi0=...`) is shown as its colour, the figure's title keeping the spec."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = 2
    trace = ctf.Trace(position=np.tile(np.array([[[-5.0, 0.0], [5.0, 0.0]]]), (k, 1, 1)),
                      heading=np.zeros((k, 2)), setpoint=np.zeros((k, 2, 2)), flag=np.zeros((k, 2), bool),
                      score=np.array([[0, 0], [1, 3]]))
    fig, ax = plt.subplots()
    long_spec = "hybrid:pi0=runs/pursuit/pi0/agent.npz,pi1=runs/pursuit/pi1/agent.npz"
    view = ctf.FieldView(ax, trace, CFG, names=("normal", long_spec))
    view.show(1)
    assert view.title.get_text().endswith("normal 1 : 3 blue")
    plt.close(fig)


def test_a_stopped_tournament_resumes_with_the_settings_left_and_writes_what_one_call_would(tmp_path, monkeypatch):
    """`run_tournament` keeps each noise setting once played; a second call after a stop plays only the
    settings left, and its ctf.json holds the same games as an uninterrupted call's."""
    args = dict(games=2, seconds=1.0, noise=((0.2, 0.0), (0.0, 0.3)), seed=3, red="normal", blue="normal",
                progress=False)
    whole = ctf.run_tournament(tmp_path / "whole", **args)
    played, real = [], ctf.play_jit

    def stopped_after_one(*a, **k):
        if played:
            raise KeyboardInterrupt
        played.append(1)
        return real(*a, **k)

    monkeypatch.setattr(ctf, "play_jit", stopped_after_one)
    with pytest.raises(KeyboardInterrupt):
        ctf.run_tournament(tmp_path / "resumed", **args)
    assert (tmp_path / "resumed" / ctf.PARTIAL / "setting-0.json").exists()
    calls = []
    monkeypatch.setattr(ctf, "play_jit", lambda *a, **k: calls.append(1) or real(*a, **k))
    resumed = ctf.run_tournament(tmp_path / "resumed", **args)
    assert len(calls) == 1  # the second setting only
    assert not (tmp_path / "resumed" / ctf.PARTIAL).exists()
    load = lambda r: json.loads(Path(r["json"]).read_text())  # noqa: E731
    assert [s["games"] for s in load(resumed)["settings"]] == [s["games"] for s in load(whole)["settings"]]
    assert resumed["rows"] == whole["rows"]
    # another agent or other noise in the same folder is another tournament: the kept setting is not reused
    kept = load(whole)["settings"][1]
    ctf.PartialTournament(tmp_path / "other", "id-a").save(1, kept, None)
    assert ctf.PartialTournament(tmp_path / "other", "id-a").load(1, (0.0, 0.3)) == (kept, None)
    assert ctf.PartialTournament(tmp_path / "other", "id-b").load(1, (0.0, 0.3)) is None
    assert ctf.PartialTournament(tmp_path / "other", "id-a").load(1, (0.2, 0.0)) is None
