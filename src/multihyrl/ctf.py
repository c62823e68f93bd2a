"""Capture the flag between two controllers (App. C.3, Fig. 10), as a seeded, batched tournament.

The paper lets the normal agent and MultiHyRL play one game under position noise and reports
that the normal agent "gets stuck numerous times in front of an obstacle, which allows the
MultiHyRL agent to score points easily". Here many games run in one jitted simulation
(`play`: `lax.scan` over samples, every game in the batch axis) and `run_tournament` turns the
anecdote into a mean score difference with a 95% interval.

Rules (App. C.3; the details the text leaves open follow the authors' script, docs/METHOD.md §13):

- Field: obstacles of radius 0.5 at (0, 0) and (+-2.75, +-2.75) (the `ctf` layout); the red
  player's base and flag at (-5, 0), the blue player's at (5, 0) (exchanged in a swapped game).
  Red is the normal agent and blue MultiHyRL by default; both start at their bases facing the
  other base.
- Set points: each player's is the opposing flag. A player within `grab_radius` of the opposing
  base, while no flag is held, grabs the flag; its set point becomes its own base and the other
  player's set point the carrier's current position (it chases the carrier). At most one flag is
  held at a time (the authors' script: a chaser cannot grab). Should both reach the opposing
  bases at the same sample, the nearer grabs, an exact tie is a seeded coin flip.
- Tag: the chaser within `tag_radius` of the carrier resets the carrier to its base and the
  flag returns. Score: a carrier within `grab_radius` of its own base scores one point and the
  flag returns (both set points are again the opposing flags). Head-on: the players within
  `collide_radius` of each other while no flag is held are both reset to their bases.
- Obstacles and the world box: a player that touches an obstacle or leaves [-10, 10]^2 is
  reset to its base (a flag it carries returns). Each reset is counted per player and cause.
- Each player sees the other as an obstacle of radius 0.1 (in its image and, for MultiHyRL, in
  its relaxed Voronoi partition and sets, appended as obstacle N), except while it chases the
  other as the flag carrier: then the other is its set point and is moved out of sight
  (to `hidden_at`, as the authors' script moves it to (100, 100)).
- Noise: eq. 15 with the same signal for both players (`sim.noise.square_wave_sign`, sample 0
  noiseless); with a phase of 1 the signal is sign-flipped (the other phase of the square wave).

Timing of events. Obstacle contact and leaving the world are found inside each 50 ms hold on
`substeps` chords of the exact arc, each chord tested exactly against the obstacle discs and the
box (as `sim.simulate` does); the player stops at the crossing and is reset at the next sample.
The game events (grab, score, tag, head-on) are tested on the true positions at each sample, as
the authors' script tests them at each jump. At sample k the order is: resets from the last hold,
tag or head-on, score, grab; then the set points, the per-player layouts, the noise, both
controllers' decisions, and the hold.

Controllers. Any `multihyrl.types.Controller` plays. Its logic is initialised once per game
(`Controller.init` at the base, vmapped over games) and kept through resets, as in the authors'
script (MultiHyRL's (q, lambda) re-focuses by the jump map at the next sample). Decisions run
batched over games (`Controller.act`, the CNN over the whole batch): set points and layouts differ
per game, so each player acts in its own set-point frame (positions and obstacle centres minus its
set point, p* = (0, 0)). For every controller of this package that changes nothing but float
rounding: the observation of Sec. 3.1 ([e_p, e_theta] and the body-frame image), h^trans
(eqs. 27-30) and the relaxed Voronoi cells depend only on positions relative to p* and to each
other (`tests/test_ctf.py` checks it against a per-game call at world coordinates). A vmap of
`act` over games would run the CNN one image at a time, 10x slower. A controller that reads
absolute positions would need that vmap.

Speed: 200 games of 250 s (1,000,000 game samples, normal vs MultiHyRL: three CNN evaluations
each) take about 75-95 s on a 2-core CPU, compilation included (docs/results/ctf/).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import report
from .config import EVAL, EnvConfig
from .env import error_vector, integrate, render_image_batch_last_in_scan
from .errors import MultiHyRLError
from .figures import AGENT_COLOURS, OBSTACLE
from .layouts import Layout, visible_bound
from .sim.noise import square_wave_sign
from .sim.simulate import box_exit, first_entry
from .types import Array, Controller, Perceived

RED, BLUE = 0, 1
PLAYERS = ("red", "blue")
DEFAULT_NOISE = ((0.2, 0.0), (0.0, 0.0), (0.0, 0.3), (0.05, 0.1))
"""App. C.3's setting (eps_p = 0.2) first, then Sec. 5's other three (`sim.noise.PAPER_NOISE`)."""
NOISE_PHASES = ("fixed", "random")
RESET_CAUSES = ("tagged", "head_on", "obstacle_contact", "left_world")


@dataclass(frozen=True)
class CTFConfig:
    """The field and rules of App. C.3 (values: the paper and the authors' script, docs/METHOD.md §13)."""

    obstacles: tuple[tuple[float, float], ...] = ((0.0, 0.0), (2.75, 2.75), (2.75, -2.75), (-2.75, -2.75),
                                                  (-2.75, 2.75))
    obstacle_radius: float = 0.5
    red_base: tuple[float, float] = (-5.0, 0.0)  # the normal agent's base and flag (unswapped)
    blue_base: tuple[float, float] = (5.0, 0.0)  # MultiHyRL's
    grab_radius: float = 0.5  # grabbing the opposing flag, and bringing it home
    tag_radius: float = 0.5  # the chaser tags the carrier
    collide_radius: float = 0.5  # head-on meeting with no flag held
    other_radius: float = 0.1  # the other player as an obstacle
    hidden_at: tuple[float, float] = (100.0, 100.0)  # where a chased carrier is moved out of the chaser's sight
    seconds: float = 250.0  # 5,000 samples
    substeps: int = 10  # chords per hold (5 ms), as `sim.SimConfig`
    env: EnvConfig = field(default_factory=lambda: EVAL)

    @property
    def dt(self) -> float:
        return self.env.dt

    @property
    def n_samples(self) -> int:
        return max(1, int(round(self.seconds / self.dt)))

    def field_layout(self) -> Layout:
        """The obstacles of the field (the `ctf` layout of `layouts.library`)."""
        return Layout(centres=self.obstacles, radii=self.obstacle_radius, setpoint=self.red_base, name="ctf")

    @property
    def max_visible(self) -> int:
        """Obstacles a player's image can show at once: the field's bound plus the other player."""
        return visible_bound(self.field_layout(), self.env) + 1


class Match(NamedTuple):
    """What is fixed for each game of a batch (B games; players red = 0, blue = 1)."""

    bases: Array  # (B, 2, 2): each player's base (and flag)
    home_heading: Array  # (B, 2): at its base, a player faces the other base
    eps: Array  # (B, 2): (eps_p, eps_xi) of eq. 15
    phase: Array  # (B,) int32 in {0, 1}: phase of the square wave (1: the sign-flipped signal)


class GameState(NamedTuple):
    """The state of B games at a sample: true poses, flags, set points, scores and counters."""

    position: Array  # (B, 2, 2) float32: true position of each player
    heading: Array  # (B, 2) float32
    flag: Array  # (B, 2) bool: player i carries the opponent's flag (at most one True per game)
    setpoint: Array  # (B, 2, 2) float32: each player's current set point
    score: Array  # (B, 2) int32
    grabs: Array  # (B, 2) int32: flags grabbed
    tags: Array  # (B, 2) int32: carriers tagged (as the chaser)
    tagged: Array  # (B, 2) int32: resets, tagged as the carrier
    head_on: Array  # (B, 2) int32: resets, head-on meeting with no flag held
    obstacle_contact: Array  # (B, 2) int32: resets, touched an obstacle
    left_world: Array  # (B, 2) int32: resets, left the world box
    hit: Array  # (B, 2) bool: touched an obstacle in the last hold (reset at this sample)
    left: Array  # (B, 2) bool: left the world in the last hold
    key: Array  # (B, 2) uint32: the game's key for tie-breaks
    logic: Any  # (red logic, blue logic): each controller's logic state, leading axis B


class Trace(NamedTuple):
    """Game 0 at every sample, after the rules (what the players act on); K samples."""

    position: Array  # (K, 2, 2)
    heading: Array  # (K, 2)
    setpoint: Array  # (K, 2, 2)
    flag: Array  # (K, 2)
    score: Array  # (K, 2)


# ----------------------------------------------------------------------------- the rules
def match_of(cfg: CTFConfig, swap, eps, phase) -> Match:
    """Bases (exchanged where `swap`), headings facing the other base, noise per game."""
    swap = jnp.asarray(swap, bool)
    red, blue = jnp.asarray(cfg.red_base, jnp.float32), jnp.asarray(cfg.blue_base, jnp.float32)
    own = jnp.where(swap[:, None, None], jnp.stack([blue, red]), jnp.stack([red, blue]))
    ahead = own[:, ::-1] - own
    return Match(bases=own, home_heading=jnp.arctan2(ahead[..., 1], ahead[..., 0]),
                 eps=jnp.asarray(eps, jnp.float32), phase=jnp.asarray(phase, jnp.int32))


def set_points(flag, position, bases):
    """Each player's set point (B, 2, 2): its own base while it carries the flag, the carrier's
    position while the other carries, else the opposing flag (at the opposing base)."""
    other_carries = flag[:, ::-1, None]
    return jnp.where(flag[..., None], bases, jnp.where(other_carries, position[:, ::-1], bases[:, ::-1]))


def new_game(match: Match, keys, logic=()) -> GameState:
    """Both players at their bases facing the other base, no flag held, nothing counted."""
    n = match.bases.shape[0]
    zeros = jnp.zeros((n, 2), jnp.int32)
    no = jnp.zeros((n, 2), bool)
    return GameState(position=match.bases, heading=match.home_heading, flag=no,
                     setpoint=set_points(no, match.bases, match.bases), score=zeros, grabs=zeros, tags=zeros,
                     tagged=zeros, head_on=zeros, obstacle_contact=zeros, left_world=zeros, hit=no, left=no,
                     key=jnp.asarray(keys), logic=logic)


def reset_to_base(state: GameState, which, match: Match) -> GameState:
    """Players `which` (B, 2) back at their bases facing the other base; a flag they carry returns."""
    return state._replace(position=jnp.where(which[..., None], match.bases, state.position),
                          heading=jnp.where(which, match.home_heading, state.heading), flag=state.flag & ~which)


def hold_event_resets(state: GameState, match: Match) -> GameState:
    """A player that touched an obstacle or left the world in the last hold is reset."""
    out = reset_to_base(state, state.hit | state.left, match)
    return out._replace(obstacle_contact=out.obstacle_contact + state.hit, left_world=out.left_world + state.left,
                        hit=jnp.zeros_like(state.hit), left=jnp.zeros_like(state.left))


def player_distance(position):
    """|p_red - p_blue| per game, (B,)."""
    return jnp.linalg.norm(position[:, 0] - position[:, 1], axis=-1)


def meeting(state: GameState, match: Match, cfg: CTFConfig) -> GameState:
    """Tag (the chaser within tag_radius of the carrier: the carrier is reset, the flag returns)
    or head-on (within collide_radius, no flag held: both are reset)."""
    d = player_distance(state.position)
    held = jnp.any(state.flag, axis=-1)
    tag = held & (d <= cfg.tag_radius)
    head_on = ~held & (d <= cfg.collide_radius)
    caught = state.flag & tag[:, None]
    chaser = state.flag[:, ::-1] & tag[:, None]
    both = jnp.broadcast_to(head_on[:, None], state.flag.shape)
    out = reset_to_base(state, caught | both, match)
    return out._replace(tags=out.tags + chaser, tagged=out.tagged + caught, head_on=out.head_on + both)


def score(state: GameState, match: Match, cfg: CTFConfig) -> GameState:
    """A carrier within grab_radius of its own base scores one point; the flag returns."""
    home = jnp.linalg.norm(state.position - match.bases, axis=-1) <= cfg.grab_radius
    scored = state.flag & home
    return state._replace(flag=state.flag & ~scored, score=state.score + scored)


def grab(state: GameState, match: Match, cfg: CTFConfig, coin) -> GameState:
    """While no flag is held, a player within grab_radius of the opposing base grabs the flag.
    Both at once: the nearer; an exact tie goes to red where `coin` (B,) bool, else to blue."""
    d = jnp.linalg.norm(state.position - match.bases[:, ::-1], axis=-1)
    can = (d <= cfg.grab_radius) & ~jnp.any(state.flag, axis=-1, keepdims=True)
    red_first = (d[:, 0] < d[:, 1]) | ((d[:, 0] == d[:, 1]) & coin)
    both = can[:, 0] & can[:, 1]
    winner = jnp.where(both[:, None], jnp.stack([red_first, ~red_first], axis=-1), can)
    return state._replace(flag=state.flag | winner, grabs=state.grabs + winner)


def apply_rules(state: GameState, match: Match, cfg: CTFConfig, k) -> GameState:
    """Every rule at sample k, in order (module docstring), then the set points."""
    coin = jax.vmap(lambda key: jax.random.bernoulli(jax.random.fold_in(key, k)))(state.key)
    state = hold_event_resets(state, match)
    state = meeting(state, match, cfg)
    state = score(state, match, cfg)
    state = grab(state, match, cfg, coin)
    return state._replace(setpoint=set_points(state.flag, state.position, match.bases))


def obstacle_centres(position, flag, cfg: CTFConfig):
    """Each player's obstacles (B, 2, N + 1, 2): the field, then the other player, which is moved
    to `hidden_at` while this player chases it (the other carries the flag)."""
    n = position.shape[0]
    field_ = jnp.broadcast_to(jnp.asarray(cfg.obstacles, jnp.float32), (n, 2, len(cfg.obstacles), 2))
    other = jnp.where(flag[:, ::-1, None], jnp.asarray(cfg.hidden_at, jnp.float32), position[:, ::-1])
    return jnp.concatenate([field_, other[:, :, None, :]], axis=2)


def obstacle_radii(cfg: CTFConfig):
    """(N + 1,): the field's radius for each obstacle, then `other_radius` for the other player."""
    return jnp.asarray([cfg.obstacle_radius] * len(cfg.obstacles) + [cfg.other_radius], jnp.float32)


def player_layout(centres, cfg: CTFConfig) -> Layout:
    """A layout of one player's obstacles, centres (..., N + 1, 2) (one set per game)."""
    return Layout(centres=centres, radii=obstacle_radii(cfg), setpoint=jnp.zeros(2, jnp.float32),
                  name="ctf-player", max_visible=cfg.max_visible)


def noise(k, match: Match):
    """Eq. 15 at sample k, one signal for both players: (dp (B, 2), dtheta (B,)); 0 at sample 0."""
    m = square_wave_sign(k + match.phase) * (jnp.asarray(k) > 0)
    return jnp.stack([m * match.eps[:, 0], -m * match.eps[:, 0]], axis=-1), m * match.eps[:, 1]


def hold(position, heading, action, cfg: CTFConfig):
    """The input held for dt on `substeps` chords of the exact arc (eq. 4). A player stops where
    a chord first touches an obstacle or leaves the world; returns (position, heading, hit, left)."""
    centres = jnp.asarray(cfg.obstacles, jnp.float32)
    radii = jnp.full(len(cfg.obstacles), cfg.obstacle_radius, jnp.float32)
    h = cfg.dt / cfg.substeps

    def chord(c, _):
        p, th, hit, left = c
        stopped = hit | left
        nxt, nth = integrate(p, th, action, h)
        d = nxt - p
        s_obs, _ = first_entry(p[..., None, :], d[..., None, :], centres, radii)
        s_col = jnp.min(s_obs, axis=-1)
        s_out = box_exit(p, d, cfg.env.world_bound)
        s = jnp.minimum(s_col, s_out)
        event = jnp.isfinite(s) & ~stopped
        frac = jnp.where(event, s, 1.0)
        p = jnp.where(stopped[..., None], p, p + frac[..., None] * d)
        th = jnp.where(stopped | event, th, nth)
        return (p, th, hit | (event & (s_col <= s_out)), left | (event & (s_out < s_col))), None

    no = jnp.zeros(heading.shape, bool)
    (p, th, hit, left), _ = jax.lax.scan(chord, (position, heading, no, no), None, length=cfg.substeps)
    return p, th, hit, left


# ----------------------------------------------------------------------------- the players
def _batched(tree):
    return jax.tree_util.tree_map(lambda x: x[:, None], tree)


def _unbatched(tree):
    return jax.tree_util.tree_map(lambda x: x[:, 0], tree)


def init_logic(controller: Controller, keys, position, heading, centres, setpoint, cfg: CTFConfig):
    """`Controller.init` of each game (a one-game call vmapped over games), in the set-point frame."""

    def one(key, p, th, c, sp):
        return controller.init(key[None], (p - sp)[None], th[None], player_layout(c - sp, cfg),
                               jnp.zeros(2, jnp.float32))

    return _unbatched(jax.vmap(one)(keys, position, heading, centres, setpoint))


def decide(controller: Controller, logic, position, heading, k, centres, setpoint, cfg: CTFConfig,
           per_game: bool = False):
    """One player's observation (Sec. 3.1) and decision at sample k for every game: position (B, 2)
    and heading (B,) perceived, centres (B, N + 1, 2), setpoint (B, 2). Batched in each game's
    set-point frame, or with `per_game` one `Controller.act` call per game (vmapped) at world
    coordinates: right for any controller, about 10x slower (the CNN then sees one image at a time)."""
    t = k * cfg.dt
    if per_game:
        def one(lg, p, th, c, sp):
            layout = player_layout(c, cfg)
            obs = Perceived(error_vector(sp, p[None], th[None]),
                            render_image_batch_last_in_scan(layout, p[None], th[None], t, cfg.env))
            a, lg = controller.act(lg, obs, p[None], th[None], t, layout, sp)
            return a[0], lg

        action, logic = jax.vmap(one)(_batched(logic), position, heading, centres, setpoint)
        return jnp.clip(action, -1.0, 1.0), _unbatched(logic)
    p = position - setpoint
    layout = player_layout(centres - setpoint[:, None, :], cfg)
    origin = jnp.zeros(2, jnp.float32)
    obs = Perceived(error_vector(origin, p, heading), render_image_batch_last_in_scan(layout, p, heading, t, cfg.env))
    action, logic = controller.act(logic, obs, p, heading, t, layout, origin)
    return jnp.clip(action, -1.0, 1.0), logic


def frame_invariant(controller: Controller, cfg: CTFConfig, n: int = 8, seed: int = 0) -> bool:
    """Whether batched set-point-frame decisions equal per-game world-frame ones (`decide`) on n
    random states: actions within 1e-4 and identical integer logic (MultiHyRL's q and lambda)."""
    rng = np.random.default_rng(seed)
    position = jnp.asarray(rng.uniform(-6, 6, (n, 2)), jnp.float32)
    heading = jnp.asarray(rng.uniform(-math.pi, math.pi, n), jnp.float32)
    other = jnp.asarray(rng.uniform(-6, 6, (n, 2)), jnp.float32)
    bases = np.asarray([cfg.red_base, cfg.blue_base], np.float32)
    setpoint = jnp.asarray(bases[rng.integers(0, 2, n)] + rng.normal(0, 0.5, (n, 2)), jnp.float32)
    field_ = jnp.broadcast_to(jnp.asarray(cfg.obstacles, jnp.float32), (n, len(cfg.obstacles), 2))
    centres = jnp.concatenate([field_, other[:, None]], axis=1)
    logic = init_logic(controller, game_keys(seed, n), position, heading, centres, setpoint, cfg)
    both = jax.jit(lambda c, lg: [decide(c, lg, position, heading, 10, centres, setpoint, cfg, per_game=m)
                                  for m in (False, True)])
    (a, lg), (a_ref, lg_ref) = both(controller, logic)
    leaves = zip(jax.tree_util.tree_leaves(lg), jax.tree_util.tree_leaves(lg_ref))
    same_logic = all(np.array_equal(x, y) for x, y in leaves if not jnp.issubdtype(x.dtype, jnp.floating))
    return bool(np.allclose(a, a_ref, atol=1e-4)) and same_logic


def play(red: Controller, blue: Controller, cfg: CTFConfig, noise_eps, keys, swap, phase=None,
         per_game: tuple[bool, bool] = (False, False)):
    """B games of capture the flag (App. C.3): noise_eps (B, 2) = (eps_p, eps_xi), keys (B, 2)
    (each game's logic draws and tie-breaks), swap (B,) bool (bases exchanged), phase (B,) in
    {0, 1} (square-wave phase; default 0), per_game: `decide`'s mode for red and blue.
    Returns (final GameState, Trace of game 0)."""
    keys = jnp.asarray(keys)
    n = keys.shape[0]
    phase = jnp.zeros(n, jnp.int32) if phase is None else phase
    match = match_of(cfg, swap, noise_eps, phase)
    k_red, k_blue, k_rules = jax.vmap(lambda k: jax.random.split(k, 3))(keys).transpose(1, 0, 2)
    state = new_game(match, k_rules)
    centres = obstacle_centres(state.position, state.flag, cfg)
    logic = tuple(init_logic(c, k, state.position[:, i], state.heading[:, i], centres[:, i], state.setpoint[:, i], cfg)
                  for i, (c, k) in enumerate(((red, k_red), (blue, k_blue))))
    state = state._replace(logic=logic)

    def sample(s: GameState, k):
        s = apply_rules(s, match, cfg, k)
        dp, dth = noise(k, match)
        p_seen, th_seen = s.position + dp[:, None], s.heading + dth[:, None]
        centres = obstacle_centres(s.position, s.flag, cfg)
        decisions = [decide(c, s.logic[i], p_seen[:, i], th_seen[:, i], k, centres[:, i], s.setpoint[:, i], cfg,
                            per_game[i]) for i, c in enumerate((red, blue))]
        action = jnp.stack([a for a, _ in decisions], axis=1)
        record = Trace(s.position[0], s.heading[0], s.setpoint[0], s.flag[0], s.score[0])
        position, heading, hit, left = hold(s.position, s.heading, action, cfg)
        return s._replace(position=position, heading=heading, hit=hit, left=left,
                          logic=tuple(lg for _, lg in decisions)), record

    final, trace = jax.lax.scan(sample, state, jnp.arange(cfg.n_samples))
    # events of the last hold still count (a final reset leaves the scores as they are)
    final = hold_event_resets(final, match)
    return final, trace


play_jit = jax.jit(play, static_argnames=("cfg", "per_game"))


# ----------------------------------------------------------------------------- the tournament
def game_keys(seed: int, games: int):
    """One key per game, from (seed, game index) only: every noise setting replays the same draws."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(games))


def noise_phases(seed: int, games: int, mode: str) -> np.ndarray:
    """Square-wave phase per game: all 0 (`fixed`) or seeded coin flips (`random`)."""
    if mode not in NOISE_PHASES:
        raise MultiHyRLError(f"--noise-phase {mode}: expected one of {', '.join(NOISE_PHASES)}")
    if mode == "fixed":
        return np.zeros(games, np.int32)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 2**31 - 1)  # a stream no game index reaches
    return np.asarray(jax.random.bernoulli(key, 0.5, (games,)), np.int32)


def mean_interval(x, level: float = 0.95) -> tuple[float, float | None, float | None]:
    """Mean and its two-sided t interval (None without two values)."""
    from scipy.stats import t as student

    x = np.asarray(x, np.float64)
    m = float(x.mean())
    if x.size < 2:
        return m, None, None
    half = float(student.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - half, m + half


def game_records(final: GameState, stats: tuple[dict, dict], swap, phase) -> list[dict]:
    """Per game: the side, the phase and, per player, score, grabs, tags and resets by cause."""
    arr = jax.tree_util.tree_map(np.asarray, final._replace(logic=()))
    stats = [{k: np.asarray(v) for k, v in s.items()} for s in stats]
    out = []
    for g in range(arr.score.shape[0]):
        rec: dict = {"game": g, "swapped": bool(swap[g]), "phase": int(phase[g])}
        for i, name in enumerate(PLAYERS):
            rec[name] = {"score": int(arr.score[g, i]), "grabs": int(arr.grabs[g, i]), "tags": int(arr.tags[g, i]),
                         "resets": {c: int(getattr(arr, c)[g, i]) for c in RESET_CAUSES},
                         **{k: int(v[g]) for k, v in stats[i].items() if k.endswith("switches")}}
        out.append(rec)
    return out


def summarise(records: list[dict], eps, red: str, blue: str) -> dict:
    """One noise setting: mean scores, the mean of blue minus red with a 95% t interval, wins /
    draws / losses (blue's win rate with its Wilson interval), mean grabs, tags and resets."""
    score = np.array([[r[p]["score"] for p in PLAYERS] for r in records], np.float64)
    diff = score[:, 1] - score[:, 0]
    mean, lo, hi = mean_interval(diff)
    n = len(records)
    wins, draws = int(np.sum(diff > 0)), int(np.sum(diff == 0))
    w_lo, w_hi = report.wilson_interval(wins, n)
    row = {"eps_p": float(eps[0]), "eps_xi": float(eps[1]), "games": n, "red": red, "blue": blue,
           "red_score": round(float(score[:, 0].mean()), 3), "blue_score": round(float(score[:, 1].mean()), 3),
           "diff": round(mean, 3), "diff_lo": None if lo is None else round(lo, 3),
           "diff_hi": None if hi is None else round(hi, 3), "blue_wins": wins, "draws": draws,
           "red_wins": n - wins - draws, "blue_win_rate": round(wins / n, 3),
           "blue_win_lo": round(w_lo, 3), "blue_win_hi": round(w_hi, 3)}
    for key in ("grabs", "tags"):
        for p in PLAYERS:
            row[f"{p}_{key}"] = round(float(np.mean([r[p][key] for r in records])), 3)
    for cause in RESET_CAUSES:
        for p in PLAYERS:
            row[f"{p}_{cause}"] = round(float(np.mean([r[p]["resets"][cause] for r in records])), 3)
    swapped = np.array([r["swapped"] for r in records])
    for side, mask in (("unswapped", ~swapped), ("swapped", swapped)):
        row[f"diff_{side}"] = round(float(diff[mask].mean()), 3) if mask.any() else None
    return row


def _fmt(x) -> str:
    return "" if x is None else f"{x:.2f}"


def markdown_summary(rows: list[dict], head: str) -> str:
    """The tournament's table: one row per noise setting."""
    table = [{"noise (eps_p, eps_xi)": f"({r['eps_p']:g}, {r['eps_xi']:g})", "games": r["games"],
              f"{r['red']} (red)": _fmt(r["red_score"]), f"{r['blue']} (blue)": _fmt(r["blue_score"]),
              "blue - red [95% CI]": f"{_fmt(r['diff'])} [{_fmt(r['diff_lo'])}, {_fmt(r['diff_hi'])}]",
              "blue W / D / L": f"{r['blue_wins']} / {r['draws']} / {r['red_wins']}",
              "grabs r / b": f"{_fmt(r['red_grabs'])} / {_fmt(r['blue_grabs'])}",
              "tags r / b": f"{_fmt(r['red_tags'])} / {_fmt(r['blue_tags'])}",
              "obstacle r / b": f"{_fmt(r['red_obstacle_contact'])} / {_fmt(r['blue_obstacle_contact'])}",
              "left world r / b": f"{_fmt(r['red_left_world'])} / {_fmt(r['blue_left_world'])}",
              "head-on": _fmt(r["red_head_on"]),
              "diff by side": f"{_fmt(r['diff_unswapped'])} / {_fmt(r['diff_swapped'])}"} for r in rows]
    return head + "\n\n" + report.markdown_table(table) + "\n"


def run_tournament(out, games: int = 200, seconds: float = 250.0, noise=DEFAULT_NOISE, seed: int = 0,
                   swap_bases: bool = False, red: str = "normal", blue: str = "hybrid", noise_phase: str = "fixed",
                   progress: bool = True) -> dict:
    """`multihyrl experiment ctf`: `games` games per noise setting (half with the bases exchanged
    with `swap_bases`), each setting one batched, jitted `play`; writes ctf.json, ctf.md, ctf.png
    (still frames of game 0 of the first setting) and ctf.gif (that game animated) under `out`.
    Resumable: each noise setting, once played, is kept in `out/partial/` (`PartialTournament`), so a call
    stopped part way and made again with the same settings and agents plays only the settings left, and
    writes what one uninterrupted call would (the wall times aside)."""
    from tqdm import tqdm

    from .agents import make_controller

    noise = [tuple(float(v) for v in e) for e in noise]
    if games < 1 or (swap_bases and games % 2):
        raise MultiHyRLError(f"--games {games}: need at least 1 game, and an even number with --swap-bases")
    if not (math.isfinite(seconds) and seconds > 0) or not noise:
        raise MultiHyRLError("ctf needs seconds > 0 and at least one noise setting")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    cfg = CTFConfig(seconds=seconds)
    controllers = make_controller(red), make_controller(blue)
    per_game = tuple(not frame_invariant(c, cfg) for c in controllers)
    for name, slow in zip((red, blue), per_game):
        if slow:
            warnings.warn(f"ctf: '{name}' decides differently in its set-point frame; it acts one game at a time "
                          f"(correct, about 10x slower)", stacklevel=2)
    keys = game_keys(seed, games)
    swap = np.arange(games) >= games // 2 if swap_bases else np.zeros(games, bool)
    phase = noise_phases(seed, games, noise_phase)
    command = tournament_command(out, games, seconds, noise, seed, swap_bases, red, blue, noise_phase)
    partial = PartialTournament(out / PARTIAL, tournament_identity(command, controllers, per_game))
    settings, rows, traces = [], [], []
    bar = tqdm(noise, desc="ctf", unit="setting", disable=not progress)
    for i, eps in enumerate(bar):
        bar.set_postfix_str(f"{games} games, noise {eps[0]:g},{eps[1]:g}")
        if (done := partial.load(i, eps)) is not None:  # played by an earlier, interrupted call
            setting, trace = done
        else:
            t0 = time.perf_counter()
            final, trace = play_jit(*controllers, cfg, jnp.tile(jnp.asarray(eps, jnp.float32), (games, 1)), keys,
                                    jnp.asarray(swap), jnp.asarray(phase), per_game)
            final = jax.block_until_ready(final)
            wall = time.perf_counter() - t0
            records = game_records(final, tuple(c.summary(lg) for c, lg in zip(controllers, final.logic)), swap,
                                   phase)
            setting = {"noise": list(eps), "wall_s": round(wall, 2), "summary": summarise(records, eps, red, blue),
                       "games": records}
            trace = jax.tree_util.tree_map(np.asarray, trace)
            partial.save(i, setting, trace if i == 0 else None)
        rows.append(setting["summary"])
        traces.append(trace)
        settings.append(setting)
    bar.close()
    seconds_sim = sum(s["wall_s"] for s in settings)
    head = (f"# Capture the flag (App. C.3): {red} (red) vs {blue} (blue)\n\n"
            f"{games} games of {seconds:g} s ({cfg.n_samples} samples) per noise setting, seed {seed}, "
            f"{'bases swapped in half of the games' if swap_bases else 'unswapped bases'}, noise phase "
            f"{noise_phase}. blue - red: mean score difference per game with its 95% t interval; "
            f"resets per game by cause; diff by side: unswapped / swapped games.")
    md = out / "ctf.md"
    md.write_text(markdown_summary(rows, head + f"\n\nReproduce: `{command}`"))
    title = f"{red} (red) vs {blue} (blue), game 0, eps_p = {noise[0][0]:g}, eps_xi = {noise[0][1]:g}"
    png = plot_frames(traces[0], cfg, out / "ctf.png", title=title, names=(red, blue))
    gif = write_gif(traces[0], cfg, out / "ctf.gif", title=title, names=(red, blue))
    doc = {"experiment": "ctf", "red": red, "blue": blue, "games": games, "seconds_per_game": seconds,
           "samples": cfg.n_samples, "noise": [list(e) for e in noise], "seed": seed, "swap_bases": swap_bases,
           "noise_phase": noise_phase, "command": command, "per_game_decisions": list(per_game),
           "config": json_config(cfg),
           "simulation_s": round(seconds_sim, 2), "wall_s": round(time.perf_counter() - start, 2), "summary": rows,
           "settings": settings}
    report.write_json(doc, out / "ctf.json")
    partial.remove()
    return {"figure": str(png), "table": str(md), "json": str(out / "ctf.json"), "gif": str(gif),
            "seconds": doc["wall_s"], "simulation_seconds": seconds_sim, "episodes": games * len(noise),
            "rows": rows}


PARTIAL = "partial"  # a tournament's settings played so far (removed once its files are written)


def tournament_identity(command: str, controllers: tuple[Controller, Controller], per_game) -> str:
    """What decides a tournament's games: its command line (settings, seed, agent specs) and both
    controllers' parameters and static fields, so a retrained agent under the same name is not taken for
    the old one."""
    from .learning.checkpoint import params_hash

    digest = hashlib.sha256(f"{command}|{list(per_game)}".encode())
    for c in controllers:
        leaves, treedef = jax.tree_util.tree_flatten_with_path(c)
        digest.update(str(treedef).encode())
        digest.update(params_hash({jax.tree_util.keystr(k): v for k, v in leaves}).encode())
    return digest.hexdigest()


@dataclass(frozen=True)
class PartialTournament:
    """The noise settings of one tournament played so far: `setting-I.json` per setting (its summary and
    games), `trace-0.npz` for the first (the figure's game), each tagged with `tournament_identity`."""

    folder: Path
    identity: str

    def save(self, i: int, setting: dict, trace: Trace | None) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        if trace is not None:
            np.savez(self.folder / f"trace-{i}.npz", **trace._asdict())
        report.write_json({"identity": self.identity, "setting": setting}, self.folder / f"setting-{i}.json")

    def load(self, i: int, eps) -> tuple[dict, Trace | None] | None:
        """Setting `i` as saved by this tournament (same identity and noise), or None."""
        path = self.folder / f"setting-{i}.json"
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        setting = doc.get("setting", {})
        if doc.get("identity") != self.identity or setting.get("noise") != list(eps):
            return None
        if i != 0:
            return setting, None
        try:
            with np.load(self.folder / f"trace-{i}.npz") as z:
                return setting, Trace(**{k: z[k] for k in Trace._fields})
        except (OSError, ValueError, KeyError):
            return None

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def tournament_command(out, games, seconds, noise, seed, swap_bases, red, blue, noise_phase) -> str:
    """The `multihyrl experiment ctf` command line of these settings."""
    parts = ["multihyrl experiment ctf", f"--games {games}", f"--seconds {seconds:g}",
             *(f"--noise {e[0]:g},{e[1]:g}" for e in noise), f"--seed {seed}",
             *(["--swap-bases"] if swap_bases else []), f"--red {red}", f"--blue {blue}",
             f"--noise-phase {noise_phase}", f"--out {out}"]
    return " ".join(parts)


def json_config(cfg: CTFConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d["n_samples"], d["dt"] = cfg.n_samples, cfg.dt
    return d


# ----------------------------------------------------------------------------- figures
COLOURS = AGENT_COLOURS[:2]  # the red and the blue player
MAX_FRAME_NAME = 14
"""Characters of a player's name in a frame's title; a longer one is shown as its colour (the figure's title has it)."""


class FieldView:
    """One axes showing a game in the style of Fig. 10: the obstacles and bases (drawn once), both
    players (disc and heading), their image squares, dotted lines to their current set points, the
    flags (Γ, at the base or on the carrier), a short trail and the score; `show(k)` moves them to
    sample k of a `Trace`."""

    def __init__(self, ax, trace: Trace, cfg: CTFConfig, names=PLAYERS, extent: float = 7.0,
                 trail_s: float = 5.0, fontsize: float = 8):
        from matplotlib.patches import Circle, Polygon

        self.ax, self.trace, self.cfg, self.fontsize = ax, trace, cfg, fontsize
        # a long agent spec (`hybrid:pi0=...`) would run over the neighbouring frames: its colour instead
        self.names = tuple(n if len(n) <= MAX_FRAME_NAME else colour for n, colour in zip(names, PLAYERS))
        self.trail = int(round(trail_s / cfg.dt))
        self.bases = np.asarray(trace.position[0])  # the players start at their bases
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
        ax.tick_params(labelsize=fontsize - 2)
        for c in cfg.obstacles:
            ax.add_patch(Circle(c, cfg.obstacle_radius, color=OBSTACLE, lw=0))
        self.players = []
        for i, colour in enumerate(COLOURS):
            ax.add_patch(Circle(self.bases[i], cfg.grab_radius, fill=False, ls="--", lw=0.6, color=colour))
            square = Polygon(np.zeros((4, 2)), closed=True, fill=False, ls="--", lw=0.6, color=colour)
            ax.add_patch(square)
            self.players.append({
                "trail": ax.plot([], [], color=colour, lw=0.6, alpha=0.5)[0],
                "square": square,
                "disc": ax.plot([], [], "o", color=colour, ms=5)[0],
                "heading": ax.plot([], [], color=colour, lw=1.5)[0],
                "target": ax.plot([], [], ":", color=colour, lw=0.8)[0],
                "flag": ax.text(0, 0, r"$\Gamma$", color=colour, fontsize=fontsize + 4, ha="center", va="bottom",
                                fontweight="bold", zorder=10)})
        self.title = ax.set_title("", fontsize=fontsize)

    @property
    def moving(self) -> list:
        """The artists `show` changes (for blitting)."""
        return [a for art in self.players for a in art.values()] + [self.title]

    def show(self, k: int) -> None:
        tr, half = self.trace, self.cfg.env.half_width
        pos, head, sp, flag, sc = (np.asarray(a[k]) for a in tr)
        corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        lo = max(0, k - self.trail)
        for i, art in enumerate(self.players):
            c, s = math.cos(head[i]), math.sin(head[i])
            art["trail"].set_data(tr.position[lo:k + 1, i, 0], tr.position[lo:k + 1, i, 1])
            art["square"].set_xy(pos[i] + corners @ np.array([[c, s], [-s, c]]))
            art["disc"].set_data([pos[i, 0]], [pos[i, 1]])
            art["heading"].set_data([pos[i, 0], pos[i, 0] + 0.35 * c], [pos[i, 1], pos[i, 1] + 0.35 * s])
            art["target"].set_data([pos[i, 0], sp[i, 0]], [pos[i, 1], sp[i, 1]])
            # player i's flag: at its base, or with the opponent while the opponent carries it
            art["flag"].set_position(pos[1 - i] + 0.15 if flag[1 - i] else self.bases[i])
        self.title.set_text(f"t = {k * self.cfg.dt:.1f} s   {self.names[0]} {int(sc[0])} : {int(sc[1])} "
                            f"{self.names[1]}")


def frame_samples(n_samples: int, every_s: float, dt: float) -> np.ndarray:
    """Every sample index `every_s` seconds apart, from 0."""
    return np.arange(0, n_samples, max(1, int(round(every_s / dt))))


def plot_frames(trace: Trace, cfg: CTFConfig, path, title: str = "", names=PLAYERS, n_frames: int = 8,
                cols: int = 4) -> Path:
    """Still frames of one game (Fig. 10 style), evenly spaced over the game."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = np.linspace(0, trace.position.shape[0] - 1, n_frames).round().astype(int)
    rows = math.ceil(n_frames / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.3 * rows), squeeze=False)
    for ax, k in zip(axes.ravel(), ks):
        FieldView(ax, trace, cfg, names).show(int(k))
    for ax in axes.ravel()[len(ks):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_gif(trace: Trace, cfg: CTFConfig, path, title: str = "", names=PLAYERS, every_s: float = 0.5,
              size_in: float = 5.0, dpi: int = 80, duration_ms: int = 50, colours: int = 32) -> Path:
    """One game animated, a frame every `every_s` of game time (matplotlib frames, a Pillow GIF
    with one palette, `duration_ms` per frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    fig, ax = plt.subplots(figsize=(size_in, size_in), dpi=dpi)
    view = FieldView(ax, trace, cfg, names, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=7)
    view.show(0)
    fig.tight_layout()
    for a in view.moving:  # blitting: the field is drawn once, the players on top of it per frame
        a.set_animated(True)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    frames, palette = [], None
    for k in frame_samples(trace.position.shape[0], every_s, cfg.dt):
        view.show(int(k))
        fig.canvas.restore_region(background)
        for a in view.moving:
            fig.draw_artist(a)
        rgb = Image.frombuffer("RGBA", fig.canvas.get_width_height(), fig.canvas.buffer_rgba()).convert("RGB")
        if palette is None:
            palette = rgb.quantize(colors=colours, dither=Image.Dither.NONE)
        frames.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
    plt.close(fig)
    path = Path(path)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=duration_ms, loop=0, optimize=True)
    return path
