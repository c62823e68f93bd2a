"""Falsification per start: a global search over whole-episode perturbation sequences for a trace that fails.

The threat model is that of `sim.attacks` (App. B.4): at every sample k > 0 the measured pose is
perturbed by m_k = (dp_x, dp_y, dtheta) with |dp_x|, |dp_y| <= eps_p and |dtheta| <= eps_xi. Where
the shipped attacks choose m_k greedily, sample by sample, the falsifier searches the whole sequence
(m_1, ..., m_K) at once, with the victim in the loop exactly as `sim.evaluate` runs it (its policy,
supervisor logic, sample-and-hold and event detection). A trace *fails* when it collides, leaves the
world, or is not within w_bev / 2 of p* at the horizon (`types.FAILURES`: stuck, collision, out of
bounds), the failures the paper's figures count.

A candidate is `segments` pieces of equal length; piece j holds a point u_j of the unit box and two
flags: a_j, the piece perturbs by u_j * scale (constant) or by u_j * scale * m_sgn(k) (eq. 15's
alternation), scale = (eps_p, eps_p, eps_xi); b_j, the position part is meant in the world frame or
in the vehicle's body frame (rotated by the true heading, so the offset follows the vehicle: a
feedback perturbation). The square wave (every piece alternating at (1, -1, 1), world frame) and
each constant bias of `attacks.box_offsets` are points of this space and seed the first
population; the adaptive shipped attacks (`action`, `lookahead`, `switch`) run first, and their
recorded perturbations are candidates too, with `restarts` reruns of each under other random candidates
(`Reseeded`). The search is the cross-entropy method, per start: each round
simulates `population` sequences for every start in one batch, keeps the `elites` best by the
failure objective

    10 * failed + |p - p*| at the end - 2 min(min clearance, 1)

(stall far from p*, pass close to obstacles), refits a Gaussian (u, clipped to the box) and
Bernoullis (a, b) to them, and samples the next population around them, the best so far kept. It
stops after `iterations` rounds or when every start has failed.

The counterexample of a start is the perturbation sequence its best candidate *realised*, recorded
sample by sample (`Trace.perturbation`): an open-loop sequence, written as a replay file
(`write_counterexamples`) that `evaluate --attack replay:FILE` plays back. `falsify` plays the file
back through `sim.evaluate` itself, so the outcome it reports per start is the replay's, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import MultiHyRLError
from ..layouts import Layout
from ..layouts.layout import unnamed
from ..parsing import ranged
from ..types import FAILURES, Attack, EpisodeOutcome
from .attacks import SEARCH_ATTACKS, UNIT_BOX, search_attack
from .evaluate import Evaluation, anonymous, episode_keys, evaluate, simulate_batch
from .noise import Replay, square_wave_sign
from .simulate import SimConfig

FAILED = np.array([int(o) for o in FAILURES])
"""The outcomes that falsify the specification (`types.FAILURES`): stuck, collision, out of bounds."""

REPLAY_FORMAT = "multihyrl-replay/1"

ADAPTIVE = ("action", "lookahead", "switch")
"""The shipped closed-loop attacks whose recorded perturbations join the search by default
(`sim.attacks`); `mpc` may be added (`FalsifyConfig.adaptive`), at about 100 times their cost."""


@dataclass(frozen=True)
class FalsifyConfig:
    """The search of `falsify` (module docstring). Rollouts per start: at most `population` x `iterations`."""

    eps_p: float = ranged(0.2, 0)
    eps_xi: float = ranged(0.0, 0, maximum=math.pi)
    segments: int = ranged(20, 1)  # pieces of the sequence (10 samples = 0.5 s each over 10 s)
    population: int = ranged(32, 2)  # sequences simulated per start and round
    elites: int = ranged(6, 1)  # the best kept per start to refit the sampling distribution
    iterations: int = ranged(6, 1)  # rounds at most
    restarts: int = ranged(2, 0)  # reruns of each adaptive attack with other random candidates (`Reseeded`)
    min_std: float = ranged(0.15, 0)  # floor of the Gaussian's standard deviation (unit box)
    seed: int = ranged(0, 0)  # the episodes' keys (as `evaluate --seed`) and the search's draws
    adaptive: tuple[str, ...] = ADAPTIVE  # the shipped closed-loop attacks run first (`sim.attacks.SEARCH_ATTACKS`)

    def __post_init__(self):
        unknown = [k for k in self.adaptive if k not in SEARCH_ATTACKS]
        if unknown or len(set(self.adaptive)) != len(self.adaptive):
            raise MultiHyRLError(f"adaptive attacks {list(self.adaptive)}: each once, from {sorted(SEARCH_ATTACKS)}")

    @property
    def scale(self) -> np.ndarray:
        return np.array([self.eps_p, self.eps_p, self.eps_xi], np.float32)

    @classmethod
    def for_budget(cls, budget: int, population: int = 32, **fields) -> FalsifyConfig:
        """The search that spends at most `budget` rollouts per start (closed-loop episodes of the
        victim; `mpc`'s own predictions are not counted): the adaptive attacks and their restarts,
        then as many rounds of `population` as fit, keeping the best fifth of each round."""
        restarts = fields.pop("restarts", cls.restarts)
        kinds = tuple(fields.pop("adaptive", ADAPTIVE))
        adaptive = len(kinds) * (1 + restarts)
        if budget < adaptive + population:
            raise MultiHyRLError(f"budget {budget}: at least {adaptive + population} rollouts per start (the "
                                 f"{len(kinds)} shipped adaptive attacks and {restarts} restarts of each, then "
                                 f"one round of {population})")
        return cls(population=population, elites=max(1, population // 5), restarts=restarts, adaptive=kinds,
                   iterations=(budget - adaptive) // population, **fields)

    @property
    def budget(self) -> int:
        """Rollouts per start at most."""
        return len(self.adaptive) * (1 + self.restarts) + self.population * self.iterations


@dataclass(frozen=True)
class Piecewise(Attack):
    """One candidate of the search for one episode: per-sample values (K, 3) already scaled (the
    pieces expanded by `pieces`) and a per-sample body-frame flag (K,): the position part is
    rotated by the true heading where it is set."""

    values: Any = ((0.0, 0.0, 0.0),)
    body: Any = (False,)
    per_start = True  # built with one candidate per start in `sim.evaluate` (as `noise.Replay`)

    def perturbation(self, k, key, position, heading, controller, logic):
        v = jnp.asarray(self.values, jnp.float32)[k]
        c, s = jnp.cos(heading), jnp.sin(heading)
        turned = jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        return jnp.where(jnp.asarray(self.body)[k] != 0, turned, v[:2]).astype(jnp.float32), v[2]

    @property
    def label(self) -> str:
        return "piecewise"


jax.tree_util.register_dataclass(Piecewise, data_fields=["values", "body"], meta_fields=[])


@dataclass(frozen=True)
class Reseeded(Attack):
    """`attack` with its random draws salted by `salt` (0: the attack itself): the random restarts
    of a randomised closed-loop attack, each another trace from the same start (AutoAttack's
    restarts). The episodes' own keys, which the controller's logic is initialised from, stay."""

    attack: Any = None
    salt: Any = 0

    def perturbation(self, k, key, position, heading, controller, logic):
        salt = jnp.asarray(self.salt).astype(jnp.uint32)
        key = jnp.where(salt == 0, key, jax.random.fold_in(key, salt))
        return self.attack.perturbation(k, key, position, heading, controller, logic)

    @property
    def label(self) -> str:
        return self.attack.label if not self.salt else f"{self.attack.label}#{int(self.salt)}"


jax.tree_util.register_dataclass(Reseeded, data_fields=["attack", "salt"], meta_fields=[])


def pieces(u, alternate, body, n_samples: int, scale) -> Piecewise:
    """The `Piecewise` attack (leading axes kept) of pieces u (..., M, 3) in the unit box and flags
    alternate, body (..., M): piece j covers samples [j K / M, (j + 1) K / M); sample 0 is unperturbed."""
    m = u.shape[-2]
    k = jnp.arange(n_samples)
    piece = jnp.minimum(k * m // n_samples, m - 1)
    sign = jnp.where(jnp.take(alternate, piece, axis=-1), square_wave_sign(k), (k > 0).astype(jnp.float32))
    values = jnp.take(u, piece, axis=-2) * sign[..., None] * jnp.asarray(scale, jnp.float32)
    return Piecewise(values=values, body=jnp.take(body, piece, axis=-1))


def seed_population(n_starts: int, cfg: FalsifyConfig, key) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first round's (u (P, S, M, 3), alternate (P, S, M), body (P, S, M)): the square wave, the
    26 constant offsets of the box (world frame), then uniform random pieces and flags."""
    p, m = cfg.population, cfg.segments
    shipped_u = np.concatenate([np.array([[1.0, -1.0, 1.0]], np.float32), UNIT_BOX])  # square wave, then the biases
    shipped_a = np.concatenate([[True], np.zeros(len(UNIT_BOX), bool)])
    k_u, k_a, k_b = jax.random.split(key, 3)
    u = np.array(jax.random.uniform(k_u, (p, n_starts, m, 3), minval=-1.0, maxval=1.0))
    alternate = np.array(jax.random.bernoulli(k_a, 0.5, (p, n_starts, m)))
    body = np.array(jax.random.bernoulli(k_b, 0.5, (p, n_starts, m)))
    n = min(p, len(shipped_u))
    u[:n] = shipped_u[:n, None, None, :]
    alternate[:n] = shipped_a[:n, None, None]
    body[:n] = False
    return u, alternate, body


def failure_score(outcome, final_distance, min_clearance):
    """The objective the search maximises (module docstring); failed traces score above 10."""
    failed = np.isin(outcome, FAILED)
    return 10.0 * failed + final_distance - 2.0 * np.minimum(min_clearance, 1.0), failed


@jax.jit
def _refit(u, alternate, body, score, n_elites, key, min_std):
    """The next round's population per start from the elites of this one: (P, S, ...) arrays."""
    p = u.shape[0]
    order = jnp.argsort(-score, axis=0)  # (P, S), best first
    best = jnp.take_along_axis(u, order[:, :, None, None], axis=0)
    best_a = jnp.take_along_axis(alternate, order[:, :, None], axis=0)
    best_b = jnp.take_along_axis(body, order[:, :, None], axis=0)
    elite = (jnp.arange(p) < n_elites)[:, None, None]
    count = jnp.maximum(n_elites, 1)
    mean = jnp.sum(best * elite[..., None], axis=0) / count
    std = jnp.maximum(jnp.sqrt(jnp.sum(((best - mean) ** 2) * elite[..., None], axis=0) / count), min_std)
    k_u, k_a, k_b = jax.random.split(key, 3)
    new_u = jnp.clip(mean + std * jax.random.normal(k_u, u.shape), -1.0, 1.0)

    def flags(chosen, k):
        prob = jnp.clip(jnp.sum(chosen * elite, axis=0) / count, 0.1, 0.9)
        return jax.random.uniform(k, chosen.shape) < prob

    new_a, new_b = flags(best_a, k_a), flags(best_b, k_b)
    return new_u.at[0].set(best[0]), new_a.at[0].set(best_a[0]), new_b.at[0].set(best_b[0])  # the best stays


@dataclass
class Falsification:
    """The result of `falsify` for one agent, layout and budget: per start, the worst sequence
    found (`values` (S, K, 3)), whether its replay fails, and the replay itself."""

    agent: str
    layout: Layout
    config: FalsifyConfig
    starts: np.ndarray  # (S, 3)
    values: np.ndarray  # (S, K, 3) the counterexample (or the best try) per start
    rollouts: np.ndarray  # (S,) simulated episodes spent on each start
    replay: Evaluation  # the values played back through `sim.evaluate`
    seconds: float = 0.0

    @property
    def falsified(self) -> np.ndarray:
        return np.isin(self.replay.raw.outcome, FAILED)

    @property
    def falsified_fraction(self) -> float:
        return float(np.mean(self.falsified))

    def summary(self) -> dict:
        raw = self.replay.raw
        return {"agent": self.agent, "layout": self.layout.name, "eps_p": self.config.eps_p,
                "eps_xi": self.config.eps_xi, "starts": len(self.starts),
                "falsified": int(self.falsified.sum()), "falsified_fraction": self.falsified_fraction,
                "rollouts_per_start": float(np.mean(self.rollouts)), "seconds": round(self.seconds, 1),
                "config": asdict(self.config),
                "per_start": [{"start": [round(float(v), 6) for v in self.starts[i]],
                               "falsified": bool(self.falsified[i]),
                               "outcome": EpisodeOutcome(int(raw.outcome[i])).label,
                               "final_distance": float(raw.final_distance[i]),
                               "min_clearance": float(raw.min_clearance[i]), "rollouts": int(self.rollouts[i])}
                              for i in range(len(self.starts))]}


def falsify(controller, layout: Layout, starts, cfg: FalsifyConfig = FalsifyConfig(), *, agent: str = "",
            sim: SimConfig = SimConfig(), progress=None) -> Falsification:
    """Search, for every start at once, a perturbation sequence within the budget under which
    `controller` fails (module docstring); `progress(step, falsified_so_far)` is called after each
    shipped attack and each round."""
    start_time = time.perf_counter()
    starts = np.asarray(starts, np.float32)
    n_s, n_k = len(starts), sim.n_samples
    recorded = dataclasses.replace(sim, record_trajectory=True)
    best_values = np.zeros((n_s, n_k, 3), np.float32)
    best_score = np.full(n_s, -np.inf)
    rollouts = np.zeros(n_s, np.int64)
    step = 0

    def keep(raw):  # the realised perturbations of one batch of S episodes (`Episodes`), where they score best
        nonlocal best_values, best_score
        score, _ = failure_score(raw.outcome, raw.final_distance, raw.min_clearance)
        better = score > best_score
        best_values = np.where(better[:, None, None], raw.trace.perturbation, best_values)
        best_score = np.where(better, score, best_score)

    def report(searching):
        nonlocal step
        if progress is not None:
            progress(step, int(n_s - searching.sum()))
        step += 1

    if cfg.eps_p > 0 or cfg.eps_xi > 0:
        for kind in cfg.adaptive:
            attack = search_attack(kind, cfg.eps_p, cfg.eps_xi, layout, layout.schedule())
            runs = [Reseeded(attack, salt) for salt in range(1 + cfg.restarts)]
            ev = evaluate(controller, layout, runs, starts, seed=cfg.seed, agent=agent, cfg=recorded)
            for i in range(len(runs)):
                keep(ev.setting(i))
            rollouts += len(runs)
            report(best_score < 10.0)
    u, alternate, body = _search(controller, layout, starts, cfg, sim, best_score >= 10.0, rollouts, report)
    candidate = pieces(jnp.asarray(u), jnp.asarray(alternate), jnp.asarray(body), n_k, cfg.scale)
    keep(evaluate(controller, layout, [candidate], starts, seed=cfg.seed, agent=agent, cfg=recorded).raw)
    replay = evaluate(controller, layout, [Replay(values=best_values)], starts, seed=cfg.seed, agent=agent, cfg=sim)
    return Falsification(agent=agent, layout=layout, config=cfg, starts=starts, values=best_values, rollouts=rollouts,
                         replay=replay, seconds=time.perf_counter() - start_time)


def _search(controller, layout: Layout, starts, cfg: FalsifyConfig, sim: SimConfig, done, rollouts, report):
    """The cross-entropy rounds over `Piecewise` candidates for the starts not yet `done`; the best
    pieces per start (u (S, M, 3), alternate (S, M), body (S, M)). `rollouts` is counted in place."""
    n_s, n_k, p = len(starts), sim.n_samples, cfg.population
    key = jax.random.PRNGKey(cfg.seed)
    key, k0 = jax.random.split(key)
    u, alternate, body = seed_population(n_s, cfg, k0)
    keys = episode_keys(cfg.seed, n_s, p)  # candidate-major: episode c * S + s has start s's keys, as in `evaluate`
    batch_starts = jnp.tile(jnp.asarray(starts), (p, 1))
    victim, arena, schedule = anonymous(controller), unnamed(layout), layout.schedule()
    best_score = np.full(n_s, -np.inf)
    best = [u[0].copy(), alternate[0].copy(), body[0].copy()]
    searching = ~np.asarray(done)
    for _ in range(cfg.iterations if searching.any() else 0):
        attack = pieces(jnp.asarray(u), jnp.asarray(alternate), jnp.asarray(body), n_k, cfg.scale)
        attack = jax.tree_util.tree_map(lambda x: x.reshape((p * n_s,) + x.shape[2:]), attack)
        ep = simulate_batch(victim, arena, schedule, batch_starts, attack, keys, sim)
        score, _ = failure_score(*(np.asarray(x).reshape(p, n_s) for x in (ep.outcome, ep.final_distance,
                                                                          ep.min_clearance)))
        rollouts += p * searching
        top = np.argmax(score, axis=0)
        top_score = score[top, np.arange(n_s)]
        better = top_score > best_score
        best_score = np.where(better, top_score, best_score)
        for b, x in zip(best, (u, alternate, body)):
            b[better] = x[top, np.arange(n_s)][better]
        searching &= best_score < 10.0
        report(searching)
        if not searching.any():
            break
        key, k_round = jax.random.split(key)
        u, alternate, body = (np.array(x) for x in _refit(jnp.asarray(u), jnp.asarray(alternate), jnp.asarray(body),
                                                            jnp.asarray(score), cfg.elites, k_round, cfg.min_std))
    return tuple(best)


@dataclass
class MinimalBudget:
    """Per start, the smallest position budget of a grid at which `falsify` found a counterexample
    (`minimal_budget`): an upper bound on the start's true minimal breaking budget under this search."""

    agent: str
    layout: Layout
    grid: tuple[float, ...]  # the eps_p tried, increasing
    eps_xi: float
    starts: np.ndarray  # (S, 3)
    minimal_eps_p: np.ndarray  # (S,) the first eps_p of the grid that falsified the start; inf: none did
    runs: list[Falsification]  # one per grid value, on the starts still unbroken there
    seconds: float = 0.0

    def summary(self) -> dict:
        """The JSON record: a budget none of the grid reached (inf here) is written as null, in `per_start` and in
        the median (null when half of the starts or more were never broken)."""
        finite = self.minimal_eps_p[np.isfinite(self.minimal_eps_p)]
        median = float(np.median(self.minimal_eps_p)) if len(self.starts) else math.inf
        return {"agent": self.agent, "layout": self.layout.name, "grid": list(self.grid), "eps_xi": self.eps_xi,
                "starts": len(self.starts), "broken": int(len(finite)),
                "broken_at": {f"{e:g}": int(np.sum(self.minimal_eps_p <= e)) for e in self.grid},
                "median_minimal_eps_p": _finite_or_none(median), "seconds": round(self.seconds, 1),
                "per_start": [{"start": [round(float(v), 6) for v in self.starts[i]],
                               "minimal_eps_p": _finite_or_none(float(self.minimal_eps_p[i]))}
                              for i in range(len(self.starts))]}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


class FinishedSearch(NamedTuple):
    """A search an earlier, interrupted `--min-budget` run finished, as its `falsify.json` records it."""

    falsified: np.ndarray  # (S,) bool
    seconds: float


def finished_falsification(record: str | Path, agent: str, layout: str, cfg: FalsifyConfig,
                           starts) -> FinishedSearch | None:
    """The falsified flags and seconds in a `falsify.json` that an earlier run wrote with this agent, layout,
    search config and these starts (`Falsification.summary`), or None when there is no such file or it differs
    in any of them (`--min-budget` resumes with the budgets it finished)."""
    record = Path(record)
    if not record.is_file():
        return None
    doc = json.loads(record.read_text())
    config = json.loads(json.dumps(asdict(cfg)))  # as the record has it (tuples as lists)
    same = (doc.get("agent") == agent and doc.get("layout") == layout and doc.get("config") == config
            and [s["start"] for s in doc.get("per_start", [])]
            == [[round(float(v), 6) for v in s] for s in np.asarray(starts)])
    if not same:
        return None
    return FinishedSearch(np.array([s["falsified"] for s in doc["per_start"]], bool), float(doc["seconds"]))


def minimal_budget(controller, layout: Layout, starts, grid, cfg: FalsifyConfig = FalsifyConfig(), *,
                   agent: str = "", sim: SimConfig = SimConfig(), progress=None, on_run=None,
                   finished=None) -> MinimalBudget:
    """The minimal breaking budget per start over `grid` (position budgets eps_p, in increasing
    order; the heading budget stays `cfg.eps_xi`): `falsify` at each budget in turn on the starts no
    smaller budget broke. Failure is not monotone in the budget for a finite search, so a start's
    value is the first budget of the grid at which this search broke it. `on_run(falsification)` is
    called as each budget's search ends (the command line writes its files there, so that a long
    run interrupted keeps the budgets it finished); `finished(config, starts)` may return the `FinishedSearch` that
    an earlier, interrupted call already ran with that config on those starts (None: search), which is then not
    run again and not in `runs`; its seconds count in the total."""
    grid = tuple(float(e) for e in grid)
    if not grid or any(b <= a for a, b in zip(grid, grid[1:])) or grid[0] <= 0:
        raise MultiHyRLError(f"minimal budget: the grid must be increasing positive budgets, got {list(grid)}")
    start_time = time.perf_counter()
    starts = np.asarray(starts, np.float32)
    minimal = np.full(len(starts), np.inf)
    runs, earlier = [], 0.0  # earlier: the seconds of the searches taken from their records
    for eps in grid:
        left = np.flatnonzero(~np.isfinite(minimal))
        if not len(left):
            break
        here = dataclasses.replace(cfg, eps_p=eps)
        done = finished(here, starts[left]) if finished is not None else None
        if done is not None:
            flags, earlier = done.falsified, earlier + done.seconds
        else:
            run = falsify(controller, layout, starts[left], here, agent=agent, sim=sim, progress=progress)
            flags = run.falsified
            runs.append(run)
            if on_run is not None:
                on_run(run)
        minimal[left[np.asarray(flags, bool)]] = eps
    return MinimalBudget(agent=agent, layout=layout, grid=grid, eps_xi=cfg.eps_xi, starts=starts,
                         minimal_eps_p=minimal, runs=runs, seconds=time.perf_counter() - start_time + earlier)


# ---------------------------------------------------------------------------------------------- replay files
def write_counterexamples(result: Falsification, path: str | Path) -> Path:
    """The replay file of a falsification (.npz): every start's sequence, the starts, the seed,
    the layout and the settings it was found at, in one file `--attack replay:FILE` reads."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": REPLAY_FORMAT, "agent": result.agent, "layout": result.layout.to_dict(),
            "seed": result.config.seed, "eps_p": result.config.eps_p, "eps_xi": result.config.eps_xi,
            "n_samples": int(result.values.shape[1]), "falsified": result.falsified.tolist()}
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, values=result.values.astype(np.float32), starts=result.starts.astype(np.float32),
                 meta=np.array(json.dumps(meta)))
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class ReplayFile:
    """A replay file as read back: the attack, its starts and what it was found against."""

    attack: Replay
    starts: np.ndarray  # (S, 3)
    seed: int
    layout: dict
    agent: str
    falsified: tuple[bool, ...]
    index: int | None = None  # `replay:FILE:INDEX`: the one start to show (the others are simulated beside it)


def read_counterexamples(path: str | Path) -> ReplayFile:
    """Read a file of `write_counterexamples`; a `MultiHyRLError` if it is missing or not one."""
    path = Path(path)
    if not path.is_file():
        raise MultiHyRLError(f"replay file '{path}': no such file (write one with `multihyrl falsify --out DIR`)")
    try:
        with np.load(path, allow_pickle=False) as data:
            values, starts, meta = data["values"], data["starts"], json.loads(str(data["meta"]))
    except Exception as exc:  # a zip, pickle or JSON error: not a replay file
        raise MultiHyRLError(f"replay file '{path}' is not readable ({type(exc).__name__}: {exc})") from None
    if meta.get("format") != REPLAY_FORMAT or values.ndim != 3 or values.shape[-1] != 3 or len(starts) != len(values):
        raise MultiHyRLError(f"replay file '{path}' is not a {REPLAY_FORMAT} file")
    if not np.all(np.isfinite(values)):
        raise MultiHyRLError(f"replay file '{path}' holds NaN or infinite perturbations")
    return ReplayFile(attack=Replay(values=values), starts=starts, seed=int(meta["seed"]), layout=meta["layout"],
                      agent=str(meta.get("agent", "")), falsified=tuple(meta.get("falsified", ())))


def replay_spec(spec: str, layout: Layout, seed: int) -> ReplayFile:
    """`replay:FILE[:INDEX]` for `layout` and the run's `seed`: the file, checked to have been found on
    this layout and at this seed (the episodes' keys and the obstacles decide what a sequence does),
    and the start INDEX (0-based) to show. Every start of the file is replayed in one batch, as
    `falsify` replayed them, and INDEX taken out (`Evaluation.only_start`): bit for bit the same."""
    body = spec.partition(":")[2]
    path, _, index = body.rpartition(":") if body.rpartition(":")[2].isdigit() else (body, "", "")
    if not path:
        raise MultiHyRLError(f"--attack {spec}: expected replay:FILE[:INDEX] (a file of `multihyrl falsify --out`)")
    found = read_counterexamples(path)
    mine = {k: np.asarray(v, np.float32).tolist() for k, v in layout.to_dict().items() if k in ("centres", "radii")}
    theirs = {k: np.asarray(found.layout.get(k), np.float32).tolist() for k in mine}
    if mine != theirs:
        raise MultiHyRLError(f"--attack {spec}: found on layout '{found.layout.get('name')}', not on '{layout.name}'")
    if found.seed != seed:
        raise MultiHyRLError(f"--attack {spec}: found at --seed {found.seed} (the episodes' keys); run it with "
                             f"--seed {found.seed}")
    if index:
        i = int(index)
        if i >= len(found.starts):
            raise MultiHyRLError(f"--attack {spec}: the file holds {len(found.starts)} starts (INDEX 0 to "
                                 f"{len(found.starts) - 1})")
        return dataclasses.replace(found, index=i)
    return found
