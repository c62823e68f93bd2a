"""App. C.1 and C.2: the switching set point, moving obstacles inside a hold, the animation writer."""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import assert_figure
from multihyrl import layouts
from multihyrl.layouts import Oscillation, SetpointSchedule
from multihyrl.sim import SimConfig, SquareWave, evaluate
from multihyrl.types import EpisodeOutcome as O


class Seen(NamedTuple):
    setpoint: jax.Array  # (B, 2): the p* the controller was given at the last sample
    vector: jax.Array  # (B, 2): the observed [e_p, e_theta]


@dataclass(frozen=True)
class Recorder:
    """Drives straight at `speed`, and keeps what it was given (a test controller)."""

    speed: float = 0.0
    name: str = "recorder"

    def init(self, keys, position, heading, layout, setpoint):
        n = position.shape[0]
        return Seen(jnp.broadcast_to(setpoint, (n, 2)), jnp.zeros((n, 2)))

    def act(self, logic, obs, position, heading, t, layout, setpoint):
        n = position.shape[0]
        return jnp.tile(jnp.array([self.speed, 0.0]), (n, 1)), Seen(jnp.broadcast_to(setpoint, (n, 2)), obs.vector)

    def summary(self, logic):
        return {}


jax.tree_util.register_dataclass(Recorder, data_fields=[], meta_fields=["speed", "name"])

FAR = layouts.Layout(centres=[(9.0, 9.0)], radii=0.3, name="far")


def test_schedule_switches_at_window_boundaries():
    s = SetpointSchedule(points=np.array([[3.0, 0.1], [-3.0, -0.1]], np.float32), period=10.0)
    np.testing.assert_allclose(np.asarray(s.at(jnp.array([0.0, 9.95, 10.0, 19.95, 20.0]))),
                               [[3, 0.1], [3, 0.1], [-3, -0.1], [-3, -0.1], [3, 0.1]], rtol=1e-6)
    assert s.n_windows(60.0) == 6 and s.n_windows(59.0) == 6 and SetpointSchedule.fixed((1, 2)).n_windows(60) == 1
    moving = layouts.load("moving")
    assert moving.schedule().period == 10.0 and moving.setpoint_cycle == ((3.0, 0.1), (-3.0, -0.1))
    assert layouts.from_dict(moving.to_dict()).setpoint_cycle == moving.setpoint_cycle


def test_observation_and_controller_follow_the_current_setpoint():
    """After the switch at t = 10 s the controller gets the new p* and e_p is measured to it."""
    schedule = SetpointSchedule(points=np.array([[3.0, 0.0], [-3.0, 0.0]], np.float32), period=0.5)
    cfg = SimConfig(horizon=12, record_trajectory=True, stop_at_setpoint=False)
    ev = evaluate(Recorder(), FAR, [SquareWave(0.0, 0.0)], np.array([[0.0, 1.0, 0.0]], np.float32),
                  setpoint=schedule, cfg=cfg)
    seen = ev.raw.trace.logic.setpoint[0]  # p* given at each of the 12 samples
    np.testing.assert_allclose(seen[:10], [[3.0, 0.0]] * 10)
    np.testing.assert_allclose(seen[10:], [[-3.0, 0.0]] * 2)
    vector = ev.raw.trace.logic.vector[0]
    np.testing.assert_allclose(vector[9, 0], np.hypot(3.0, 1.0), rtol=1e-5)  # e_p to (3, 0) from (0, 1)
    np.testing.assert_allclose(vector[10, 0], np.hypot(3.0, 1.0), rtol=1e-5)  # ... and to (-3, 0)
    np.testing.assert_allclose(vector[9:11, 1], [np.arctan2(-1.0, 3.0), np.arctan2(-1.0, -3.0)], rtol=1e-5)


def test_arrivals_are_counted_per_window_and_do_not_end_the_run():
    """A vehicle sitting in the ball of p* (window 1) arrives once at t = 0; then p* moves away."""
    schedule = SetpointSchedule(points=np.array([[0.0, 0.0], [5.0, 5.0]], np.float32), period=2.0)
    cfg = SimConfig(horizon=80, stop_at_setpoint=False)
    ev = evaluate(Recorder(), FAR, [SquareWave(0.0, 0.0)], np.array([[0.05, 0.0, 0.0]], np.float32),
                  setpoint=schedule, cfg=cfg)
    arrivals = ev.raw.arrival_time[0]
    assert arrivals.shape == (2,) and arrivals[0] == 0.0 and np.isinf(arrivals[1])
    assert ev.raw.outcome[0] == O.STUCK and ev.raw.time[0] == pytest.approx(4.0)


def test_the_supervisor_sees_the_current_setpoint():
    """MultiHyRL's sets move with p*: under the shipped sets, the focus and q after the switch
    are the ones of the new p* (compared with a run that has the new p* from the start)."""
    from multihyrl.agents import make_controller

    hybrid = make_controller("hybrid")
    layout = layouts.load("paper-4")
    start = np.array([[-3.5, 0.4, 0.0]], np.float32)
    switched = SetpointSchedule(points=np.array([[0.0, 0.0], [-6.0, 3.0]], np.float32), period=0.05)
    cfg = SimConfig(horizon=2, record_trajectory=True, stop_at_setpoint=False)
    a = evaluate(hybrid, layout, [SquareWave(0.0, 0.0)], start, setpoint=switched, cfg=cfg)
    members_new = np.asarray(hybrid.sets.members(layout, jnp.array([-6.0, 3.0]), a.raw.trace.position[0, 1]))
    members_old = np.asarray(hybrid.sets.members(layout, jnp.array([0.0, 0.0]), a.raw.trace.position[0, 1]))
    assert not np.array_equal(members_new, members_old)  # the two p* give different sets here
    q, lam = int(a.raw.trace.logic.q[0, 1]), int(a.raw.trace.logic.lam[0, 1])
    assert members_new[:, lam].any() and (members_new[q, lam] or not members_new[1 - q, lam])


def test_collision_with_a_moving_obstacle_inside_a_hold():
    """A vehicle at rest is hit by an obstacle moving down onto it between two samples."""
    motion = Oscillation(amplitude=((0.0, -2.0),), omega=2 * np.pi / 8, phase=(0.0,))
    layout = layouts.Layout(centres=[(0.0, 1.0)], radii=0.5, setpoint=(5.0, 0.0), name="falling", motion=motion,
                            relaxes=("O1",))
    # the obstacle's lowest point is 1.0 - 2 sin(w t) - 0.5; it reaches y = 0 at sin(w t) = 0.25
    hit = np.arcsin(0.25) / (2 * np.pi / 8)
    ev = evaluate(Recorder(), layout, [SquareWave(0.0, 0.0)], np.array([[0.0, 0.0, 0.0]], np.float32),
                  cfg=SimConfig(horizon=40))
    assert ev.raw.outcome[0] == O.COLLISION and ev.raw.hit_obstacle[0] == 0
    assert abs(float(ev.raw.time[0]) - hit) <= 0.005  # within one 5 ms chord, between samples
    assert abs(hit / 0.05 - round(hit / 0.05)) > 0.1  # the crossing is not at a sample


def test_animation_writer_on_a_five_sample_run(tmp_path):
    from PIL import Image

    from multihyrl.agents import make_controller
    from multihyrl.animate import FrameDrawer, frame_samples, tracks_from, write_animation

    layout = layouts.load("moving")
    cfg = SimConfig(horizon=5, record_trajectory=True, stop_at_setpoint=False)
    runs = [evaluate(make_controller(a), layout, [SquareWave(0.2, 0.0)], np.array([[-2.5, 0.0, 0.0]], np.float32),
                     agent=a, cfg=cfg) for a in ("normal", "hybrid")]
    tracks = tracks_from(runs)
    assert [t.end_sample for t in tracks] == [5, 5] and tracks[1].q is not None and tracks[0].q is None
    frames = frame_samples(5, fps=20.0)
    np.testing.assert_array_equal(frames, [0, 1, 2, 3, 4, 5])
    drawer = FrameDrawer(layout, layout.schedule(), tracks, extent=5.0)
    out = write_animation(drawer, frames, tmp_path / "a.gif", fps=20.0, progress=False)
    with Image.open(out) as gif:
        assert gif.n_frames == 6 and gif.size[0] >= 400
        gif.seek(5)
        gif.convert("RGB").save(tmp_path / "last.png")
    assert_figure(tmp_path / "last.png")
    with pytest.raises(Exception, match="gif or an .mp4"):
        write_animation(drawer, frames, tmp_path / "a.avi", fps=20.0, progress=False)


def test_fig8_pipeline_on_a_tiny_budget(tmp_path):
    """Every file of `experiment fig8`, and records that agree with the summary."""
    import json

    from multihyrl.moving import MovingConfig, fig8

    cfg = MovingConfig(seconds=1.5, fig8_seconds=1.0, frame_times=(0.5, 1.0), gif_fps=5.0)
    result = fig8(tmp_path, runs=3, seed=1, progress=False, cfg=cfg)
    doc = json.loads((tmp_path / "fig8.json").read_text())
    assert len(doc["runs_detail"]) == 3 * 2 * 2 and len(doc["summary"]) == 4
    for s in doc["summary"]:
        rows = [r for r in doc["runs_detail"] if (r["agent"], r["eps_p"]) == (s["agent"], s["eps_p"])]
        assert s["runs"] == 3 and s["collision_runs"] == sum(r["collision"] is not None for r in rows)
        assert s["arrivals"] == sum(r["arrivals"] for r in rows) and s["collision_ci95"][0] <= s["collision_rate"]
    starts = np.array([r["start"] for r in doc["runs_detail"][:3]])
    assert np.all(np.hypot(starts[:, 0], starts[:, 1]) <= 4.0)
    assert_figure(result["figure"])
    assert (tmp_path / "fig8.gif").stat().st_size > 0 and (tmp_path / "fig8.md").read_text().startswith("| agent")


def test_animate_cli(tmp_path, capsys):
    from PIL import Image

    from multihyrl.cli import main

    out = tmp_path / "a.gif"
    assert main(["animate", "--layout", "paper-4", "--agent", "hybrid", "--start", "-6,0.5", "--seconds", "0.25",
                 "--out", str(out), "--no-progress"]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 6  # one frame per sample at 20 fps, the start included
    assert main(["animate", "--layout", "paper-4", "--start", "-6,0.5", "--out", str(tmp_path / "a.webm")]) == 2
