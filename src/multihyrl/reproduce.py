"""`multihyrl reproduce`: MultiHyRL from nothing, as a chain of cached, resumable stages.

normal -> check -> critical -> partition -> pi0, pi1 [-> select] -> experiments -> report (docs/METHOD.md §17).

Every stage writes into its own folder `DIR/<stage>/` and finishes with `DIR/<stage>/stage.json`:
the stage's *key* (the SHA-256 of its configuration, the hashes of its inputs' outputs and the
package version) and the SHA-256 of every file it wrote. A rerun skips a stage whose key is
unchanged and whose files still hash as recorded; a changed setting reruns that stage and
everything downstream (their input hashes change). A stage killed in the middle (SIGKILL
included) leaves `DIR/<stage>/running.json` with its key: a rerun with the same key resumes
the training stages from their last checkpoint (`learning.train.drive`, which is exact) and
restarts the others (they are deterministic); a rerun with another key wipes the folder first,
except where a training's only change is a larger budget (`total_steps`): it continues from its
checkpoint, as the authors' two-stage training does, to the bits a single run would give.

One `ReproduceConfig` holds every stage's settings, the environment's constants included
(`env`: the obstacle radius, the image size, the reward weights ...), and is read from a TOML
or JSON file of its fields (`load_config`). Seeds: the normal agent, Algorithm 1 and pi_0 use
`seed`, pi_1 uses `seed + 1`; with `pi_seeds` = K > 1 each pi stage trains K seeds (pi_0: seed,
seed + 2, ...; pi_1: seed + 1, seed + 3, ...) and the `select` stage picks the pair by a fixed rule
on random layouts of their own seeds (`run_select`).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from . import __version__
from .agents import HYBRID_FAMILIES
from .config import PAPER, EnvConfig, config_from_dict
from .errors import MultiHyRLError, TrainingInterrupted
from .hybrid.critical import CriticalConfig
from .hybrid.partition import PartitionConfig
from .hybrid.policies import FAR_START_HEADINGS, Clutter, Pursuit, Sway
from .hybrid.supervisor import E_P_CAP, TURN_BAND
from .learning.ppo import PPOConfig
from .parsing import check_config, ranged
from .reproduce_report import fine_tune_dirs, write_report

if TYPE_CHECKING:
    from .learning.train import StopSignals

FORMAT = "multihyrl-reproduce/1"


@dataclass(frozen=True)
class FineTune:
    """One more `train hybrid` run of pi_q from the previous run's final weights, with its own episode
    distribution (beyond the paper): p* moving in a fraction of the episodes (`pursuit`, docs/METHOD.md
    §12.5) and far starts (`far_start_fraction`, `far_start_heading`, §12.4); the pi stage's PPO
    settings, `steps` env steps, PPO seed = the stage's seed + `seed_offset`; `obstacle_margin` grows the
    obstacles the barrier sees (§12.7); `sway` makes the focused obstacle oscillate (§12.8)."""

    steps: int
    seed_offset: int
    pursuit: Pursuit = field(default_factory=Pursuit)
    far_start_fraction: float = 0.0
    far_start_heading: str = "towards"  # `hybrid.policies.FAR_START_HEADINGS`
    obstacle_margin: float = 0.0  # metres the barrier adds to every obstacle (§12.7; 0: the paper's reward)
    sway: Sway = field(default_factory=Sway)  # the focused obstacle oscillating (§12.8; fraction 0: static)

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"a fine-tune needs steps >= 1, got {self.steps}")
        if self.far_start_heading not in FAR_START_HEADINGS:
            raise ValueError(f"far_start_heading must be one of {FAR_START_HEADINGS}, got {self.far_start_heading!r}")
        if not (math.isfinite(self.obstacle_margin) and self.obstacle_margin >= 0.0):
            raise ValueError(f"a fine-tune's obstacle_margin must be a finite number >= 0, got {self.obstacle_margin}")


SHIPPED_FINE_TUNES = (
    FineTune(steps=1_507_328, seed_offset=40, pursuit=Pursuit(fraction=0.5, max_speed=0.8)),
    FineTune(steps=1_507_328, seed_offset=50, pursuit=Pursuit(fraction=0.5, max_speed=0.8),
             far_start_fraction=0.25, far_start_heading="away"),
)
"""The two fine-tunes of the default `hybrid`'s pi_q (docs/ARTIFACTS.md): 92 PPO updates with p* moving
in half of the episodes (docs/METHOD.md §12.5), then 92 more with a quarter of the starts far from p*
and turned away from it (§12.4)."""


@dataclass(frozen=True)
class HybridTraining:
    """How one pi_q is trained (Sec. 4.4, docs/METHOD.md §12): PPO from a fresh init on the
    canonical setting restricted to M^ext_q, among 0-3 partner obstacles per episode (`clutter`,
    docs/METHOD.md §12.3; `Clutter()` is the paper's one-obstacle task), then the `fine_tunes` in
    turn; the final weights are kept (no selection)."""

    ppo: PPOConfig = field(default_factory=PPOConfig)
    set_barrier: str = "inside"  # `hybrid.policies.SET_BARRIERS`
    critical_start_fraction: float = ranged(0.0, 0, maximum=1)
    clutter: Clutter = field(default_factory=lambda: Clutter(max_partners=3))
    # updates between saved snapshots (`DIR/piQ/snapshots/`, read by pi_curve; 0: none)
    snapshot_every: int = ranged(32, 0)
    # then these, in turn, each from the last's weights (`DIR/piQ/tune-K/`); () for the base run alone
    fine_tunes: tuple[FineTune, ...] = field(default_factory=lambda: SHIPPED_FINE_TUNES)


@dataclass(frozen=True)
class RandomLayoutsConfig:
    """Fresh random (O1)-(O3) layouts (`experiments.random_layouts`), none used for any choice."""

    n_layouts: int = ranged(33, 0)
    first_seed: int = ranged(7001, 0)
    min_obstacles: int = ranged(6, 1)
    max_obstacles: int = ranged(12, 1)
    within: float = ranged(6.0, 0, exclusive=True)
    ics: str = "circle:7:40"


@dataclass(frozen=True)
class SelectionConfig:
    """The `select` stage (`pi_seeds` > 1): every (pi_0, pi_1) pair of the pi stages' seeds on
    `layouts` (random layouts used for this choice only) from starts facing p* (`layouts.ics`) and
    from `away_ics` (the same starts facing away; "" for none)."""

    layouts: RandomLayoutsConfig = field(default_factory=lambda: RandomLayoutsConfig(first_seed=6001))
    away_ics: str = "circle:7:40:0:3.141592653589793"


@dataclass(frozen=True)
class ExperimentsConfig:
    """What the experiment stages run; `compare` are shipped agents evaluated beside the
    pipeline's MultiHyRL (only meaningful with the paper's environment)."""

    fig3: bool = True
    paper_ics: str = "paper"  # starts of fig3 / fig6 / fig9: "paper" (each layout's own) or an --ics spec
    fig6_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    fig9: bool = True
    fig8_runs: int = ranged(200, 0)
    fig8_gif_fps: float = ranged(5.0, 0, exclusive=True)
    random_layouts: RandomLayoutsConfig = field(default_factory=RandomLayoutsConfig)
    # the same layouts from starts facing away from p*, over `away_horizon_s` (turning round takes time)
    random_layouts_away: RandomLayoutsConfig = field(default_factory=lambda: RandomLayoutsConfig(
        ics="circle:7:40:0:3.141592653589793"))
    away_horizon_s: float = ranged(20.0, 0, exclusive=True)
    # App. C.3: capture the flag, the pipeline's MultiHyRL (blue) against its normal agent (red), bases swapped in
    # half of the games (`multihyrl.ctf`); `ctf_games` 0 for none
    ctf_games: int = ranged(200, 0)
    ctf_seconds: float = ranged(250.0, 0, exclusive=True)
    ctf_noise: tuple[tuple[float, float], ...] = ((0.2, 0.0), (0.0, 0.0))
    # pi_curve: MultiHyRL from the pi stages' snapshots, update by update, on other random layouts
    pi_curve: RandomLayoutsConfig = field(default_factory=lambda: RandomLayoutsConfig(
        n_layouts=12, first_seed=6001, ics="circle:7:20"))
    robustness_layouts: tuple[str, ...] = ("paper-8",)
    robustness_attacks: tuple[str, ...] = ("square", "action", "lookahead", "switch")
    robustness_budgets: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.1, 0.0), (0.2, 0.0))
    robustness_ics: str = "circle:7:20"
    compare: tuple[str, ...] = ("hybrid", "authors-hybrid")
    # radians: every MultiHyRL agent's turn band (docs/METHOD.md §10.1; 0: the paper's)
    turn_band: float = ranged(TURN_BAND, 0, maximum=math.pi)
    # metres: every MultiHyRL agent's distance cap (docs/METHOD.md §10.2; 0: off), by default the default `hybrid`'s
    e_p_cap: float = ranged(float(HYBRID_FAMILIES["hybrid"]["e_p_cap"]), 0)


@dataclass(frozen=True)
class ReproduceConfig:
    """Every setting of `multihyrl reproduce`. `env` is the environment of every stage (its
    `n_res` also sets the networks' input, its `obstacle_radius` the canonical obstacle and the
    partition); the PPO configs' own `env` / `layout` / `network.n_res` are overwritten from it."""

    seed: int = ranged(0, 0)
    env: EnvConfig = PAPER
    checkpoint_every: int = ranged(10, 1)  # PPO updates between a training stage's checkpoints
    # training stages whose inputs are ready run in this many threads at once (1: in turn)
    side_by_side: int = ranged(2, 1)
    normal: PPOConfig = field(default_factory=PPOConfig)
    check_episodes: int = ranged(300, 1)
    critical: CriticalConfig = field(default_factory=CriticalConfig)
    partition: PartitionConfig = field(default_factory=PartitionConfig)
    pi0: HybridTraining = field(default_factory=HybridTraining)
    pi1: HybridTraining = field(default_factory=HybridTraining)
    pi_seeds: int = ranged(1, 1)  # PPO seeds per pi_q; more than 1 adds the `select` stage
    # K: pi_0 trains with PPO seed `seed` + 2K, pi_1 with `seed` + 2K + 1 (a seed study's K-th training seed)
    training_seed: int = ranged(0, 0)
    # where the normal agent, critical points and sets come from: "train" (the chain's own stages), "shipped"
    # (the package's files, copied), or a finished run folder whose stages are copied; "" is "train" for one
    # chain and "shipped" for a seed study
    upstream: str = ""
    seeds: tuple[int, ...] = ()  # training seeds of a seed study (`multihyrl.study`); () for one chain
    bootstrap_reps: int = ranged(20_000, 100)  # resamples behind each 95% interval of the seed study's report
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    experiments: ExperimentsConfig = field(default_factory=ExperimentsConfig)

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def _tiny_ppo() -> PPOConfig:
    return PPOConfig(n_envs=4, n_steps=128, minibatch_size=128, n_epochs=2, total_steps=2 * 4 * 128)


def _tiny_fine_tunes() -> tuple[FineTune, ...]:
    """Two one-update fine-tunes, the shape of `SHIPPED_FINE_TUNES` with one episode distribution (so
    one compiled update per pi_q)."""
    return tuple(FineTune(steps=512, seed_offset=k, pursuit=Pursuit(fraction=0.5), far_start_fraction=0.25,
                          far_start_heading="away") for k in (40, 50))


QUICK = ReproduceConfig(
    checkpoint_every=1, normal=_tiny_ppo().replace(total_steps=6 * 4 * 128), check_episodes=16,
    critical=CriticalConfig(grid=6, n_rp=2, horizon_steps=40, n_it=2, n_cp=12),
    partition=PartitionConfig(grid=80, dilation_angles=24, cache_resolution=0.05),
    pi0=HybridTraining(ppo=_tiny_ppo(), snapshot_every=1, fine_tunes=_tiny_fine_tunes()),
    pi1=HybridTraining(ppo=_tiny_ppo(), snapshot_every=1, fine_tunes=_tiny_fine_tunes()),
    experiments=ExperimentsConfig(
        paper_ics="circle:7:4", fig6_seeds=(0,), fig8_runs=2, fig8_gif_fps=0.5,
        random_layouts=RandomLayoutsConfig(n_layouts=1, ics="circle:7:4"),
        random_layouts_away=RandomLayoutsConfig(n_layouts=1, ics="circle:7:4:0:3.141592653589793"), ctf_games=2,
        ctf_seconds=3.0, ctf_noise=((0.2, 0.0),),
        pi_curve=RandomLayoutsConfig(n_layouts=1, first_seed=6001, ics="circle:7:2"),
        robustness_attacks=("square",), robustness_budgets=((0.2, 0.0),), robustness_ics="circle:7:4", compare=()))
"""`--quick`: tiny budgets end to end (a smoke test of the chain, not a result)."""


def load_config(path: str | Path | None, quick: bool = False, seed: int | None = None) -> ReproduceConfig:
    """The configuration: `QUICK` or the defaults, updated by the fields of a TOML or JSON file
    (nested tables for nested configs; unknown fields are refused), then `seed`."""
    base = QUICK if quick else ReproduceConfig()
    if path is not None:
        from .files import read_settings

        data = read_settings(path, "--config", MultiHyRLError)
        try:
            base = config_from_dict(ReproduceConfig, _merge(base.to_json(), data))
        except (ValueError, TypeError) as exc:
            raise MultiHyRLError(f"--config '{path}': not a valid reproduce config ({exc})") from None
    if seed is not None:
        base = dataclasses.replace(base, seed=seed)
    check_config(base, f"--config '{path}'" if path is not None else "reproduce")
    check_specs(base, f"--config '{path}'" if path is not None else "reproduce")
    if any(not isinstance(k, int) or isinstance(k, bool) or k < 0 for k in base.seeds) or len(set(base.seeds)) != len(
            base.seeds):
        raise MultiHyRLError(f"seeds must be distinct integers >= 0, got {list(base.seeds)}")
    return base


def check_specs(cfg: ReproduceConfig, where: str) -> None:
    """Before any work, the config's strings and pairs that name things: every start spec, the
    compared agents, the robustness attacks and layouts, the noise budgets and the upstream; one
    `MultiHyRLError` naming the field otherwise."""
    from .agents import expand_layouts, make_controller
    from .layouts import load as load_layout
    from .parsing import noise_budget
    from .robustness import check_attack
    from .sim.ics import parse as parse_ics

    ex = cfg.experiments
    checks: list[tuple[str, Callable[[], object]]] = []
    starts = {"experiments.paper_ics": ex.paper_ics, "experiments.random_layouts.ics": ex.random_layouts.ics,
              "experiments.random_layouts_away.ics": ex.random_layouts_away.ics,
              "experiments.pi_curve.ics": ex.pi_curve.ics, "experiments.robustness_ics": ex.robustness_ics,
              "selection.layouts.ics": cfg.selection.layouts.ics, "selection.away_ics": cfg.selection.away_ics}
    checks += [(name, lambda spec=spec: parse_ics(spec, (0.0, 0.0))) for name, spec in starts.items() if spec]
    checks += [(name, lambda b=b: noise_budget(",".join(str(v) for v in b), "EPS_P,EPS_XI"))
               for name, budgets in (("experiments.robustness_budgets", ex.robustness_budgets),
                                     ("experiments.ctf_noise", ex.ctf_noise)) for b in budgets]
    checks += [("experiments.compare", lambda a=a: make_controller(a)) for a in ex.compare]
    checks += [("experiments.robustness_attacks", lambda k=k: check_attack(k)) for k in ex.robustness_attacks]
    checks += [("experiments.robustness_layouts", lambda n=n: load_layout(n))
               for n in expand_layouts(list(ex.robustness_layouts))]
    for name, check in checks:
        try:
            check()
        except MultiHyRLError as exc:
            raise MultiHyRLError(f"{where}: {name}: {exc}") from None
    if cfg.upstream not in ("", "train", "shipped") and not Path(cfg.upstream).is_dir():
        raise MultiHyRLError(f"{where}: upstream must be \"train\", \"shipped\" or a run folder, got {cfg.upstream!r}")


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


# ----------------------------------------------------------------------------- stages
@dataclass(frozen=True)
class Stage:
    """One step of the chain: `run(ctx)` writes into `ctx.here`; `settings(cfg)` is the part of
    the configuration it depends on; `inputs` are the stages whose outputs it reads."""

    name: str
    inputs: tuple[str, ...]
    settings: Callable[[ReproduceConfig], object]
    run: Callable[[Context], None]
    doc: str
    trains: bool = False  # a PPO training: may run side by side with the next training stages
    budget: Callable[[ReproduceConfig], int] | None = None  # a training's PPO updates (raising it continues the run)


@dataclass(frozen=True)
class StageJob:
    """One stage to run now: its key, whether `--from` forces it, and (a training) its key
    without the budget, which a raised `total_steps` continues (`run_stage`)."""

    stage: Stage
    key: str
    force: bool = False
    continues: str = ""


@dataclass
class Context:
    cfg: ReproduceConfig
    out: Path
    progress: bool = True
    stop: StopSignals | None = None  # shared by trainings run side by side

    def dir(self, stage: str) -> Path:
        return self.out / stage

    @property
    def canonical(self) -> str:
        """The training layout: `canonical` at the configured obstacle radius."""
        if self.cfg.env.obstacle_radius == PAPER.obstacle_radius:
            return "canonical"
        from . import layouts
        from .report import write_json

        path = self.out / "canonical.json"  # rewritten each time: it follows the configuration
        write_json(layouts.load("canonical").replace(radii=self.cfg.env.obstacle_radius).to_dict(), path)
        return str(path)

    def ppo(self, cfg: PPOConfig) -> PPOConfig:
        return cfg.replace(env=self.cfg.env, layout=self.canonical,
                           network=dataclasses.replace(cfg.network, n_res=self.cfg.env.n_res))

    @property
    def eval_env(self) -> EnvConfig:
        return self.cfg.env.replace(terminate_on_collision=True, terminate_on_out_of_bounds=True)

    def agent(self, name: str) -> str:
        """An `--agent` spec for the pipeline's normal agent or MultiHyRL."""
        if name == "normal":
            return str(self.dir("normal") / "agent.npz")
        if name == "hybrid" or name.startswith("hybrid:"):
            extra = name.partition(":")[2]
            pi = {q: self.dir("select") / f"pi{q}" if self.cfg.pi_seeds > 1
                  else final_pi(self, q, pi_seeds(self.cfg, q)[0]) for q in (0, 1)}
            return _own_hybrid(self.cfg, pi[0] / "agent.npz", pi[1] / "agent.npz", self.dir("partition") / "sets.npz",
                               extra)
        raise ValueError(name)


def _train(ctx: Context, name: str, cfg: PPOConfig, seed: int, here: Path | None = None, **kwargs) -> None:
    from .learning.train import run_training

    here = ctx.dir(name) if here is None else here
    run_training(cfg, seed, here, resume=(here / "checkpoint" / "run.json").exists(), progress=ctx.progress,
                 checkpoint_every=ctx.cfg.checkpoint_every, name=name, command="multihyrl reproduce",
                 stop=ctx.stop, **kwargs)


UPSTREAM = ("normal", "critical", "partition")
"""The stages a seed study holds fixed (`ReproduceConfig.upstream`): what pi_0 and pi_1 are trained from."""

SHIPPED_UPSTREAM = {"normal": ("normal", ("agent.npz", "agent.json", "curve.csv", "curve.png")),
                    "critical": ("sets", ("critical_points.npz", "critical_points.json", "critical_points.png")),
                    "partition": ("sets", ("sets.npz", "sets.json"))}
"""Each upstream stage's files among the shipped artefacts: (folder under `artifacts/`, files)."""


def upstream_of(cfg: ReproduceConfig) -> str:
    """Where the upstream stages come from: `cfg.upstream`, or by default "train" for one chain and, for a
    seed study, "shipped" when its normal agent and critical points have the shipped ones' settings (else
    "train": the study trains them once, `study.run_study`)."""
    return cfg.upstream or ("shipped" if cfg.seeds and has_shipped_upstream_settings(cfg) else "train")


def has_shipped_upstream_settings(cfg: ReproduceConfig) -> bool:
    """Whether the normal agent's and Algorithm 1's settings are those the shipped files were made with."""
    return cfg.env == PAPER and cfg.normal == PPOConfig() and cfg.critical == CriticalConfig()


def copies_upstream(cfg: ReproduceConfig, stage: str) -> bool:
    """Whether an upstream stage copies its files instead of computing them: never with "train"; the normal
    agent and the critical points always otherwise (refused when the configuration asks for other settings
    than the source's); the sets only when the partition's settings are the source's, else they are built
    from the copied critical points (e.g. the paper's own sets, Sec. 4.3's text, from the shipped points)."""
    source = upstream_of(cfg)
    if source == "train" or stage not in UPSTREAM:
        return False
    if source == "shipped":
        if not has_shipped_upstream_settings(cfg):
            raise MultiHyRLError("upstream 'shipped': the shipped normal agent and critical points were made with the "
                                 "default settings and the paper's environment; set upstream = \"train\" to compute "
                                 "them with yours")
        return stage != "partition" or cfg.partition == PartitionConfig()
    if stage != "partition":
        return True
    theirs = _read_json(Path(source) / "config.json").get("partition")
    return theirs == json.loads(json.dumps(dataclasses.asdict(cfg.partition)))


def upstream_files(cfg: ReproduceConfig, stage: str) -> list[Path]:
    """The files an upstream stage copies when `upstream_of(cfg)` is not "train": the shipped ones, or
    those a finished run folder's stage wrote (checkpoints and bookkeeping left out)."""
    source = upstream_of(cfg)
    if source == "shipped":
        from .artifacts import ROOT

        folder, names = SHIPPED_UPSTREAM[stage]
        return [ROOT / folder / name for name in names]
    here = Path(source) / stage
    if not (here / "stage.json").exists():
        raise MultiHyRLError(f"upstream '{source}': no finished stage '{stage}' there ({here / 'stage.json'} missing)")
    return [here / name for name in sorted(output_hashes(here))]


def _upstream_key(cfg: ReproduceConfig, stage: str) -> tuple:
    """An upstream stage's key part: nothing when it trains (keys as before the field existed), else
    the source and the SHA-256 of every file it copies."""
    if not copies_upstream(cfg, stage):
        return ()
    return (upstream_of(cfg), {p.name: file_sha256(p) for p in upstream_files(cfg, stage)})


def _copy_upstream(ctx: Context, stage: str) -> bool:
    """Copy an upstream stage's files into its folder; False when the stage is to be computed."""
    if not copies_upstream(ctx.cfg, stage):
        return False
    for path in upstream_files(ctx.cfg, stage):
        if not path.exists():
            raise MultiHyRLError(f"upstream '{upstream_of(ctx.cfg)}': missing file {path}")
        target = ctx.dir(stage) / path.name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    return True


def run_normal(ctx: Context) -> None:
    """Sec. 3.2: the normal agent, PPO on the canonical setting."""
    if not _copy_upstream(ctx, "normal"):
        _train(ctx, "normal", ctx.ppo(ctx.cfg.normal), ctx.cfg.seed)


def run_check(ctx: Context) -> None:
    """The normal agent from its training starts, no noise: fraction reaching p*, touching."""
    from .artifacts import load_policy
    from .learning.check import canonical_check
    from .report import write_json

    result = canonical_check(load_policy(ctx.agent("normal")), episodes=ctx.cfg.check_episodes,
                             seed=ctx.cfg.seed, layout=ctx.canonical, config=ctx.cfg.env)
    write_json(result, ctx.dir("check") / "check.json")


def run_critical(ctx: Context) -> None:
    """Algorithm 1 on the normal agent."""
    if _copy_upstream(ctx, "critical"):
        return
    from .artifacts import load_policy
    from .hybrid.critical import find_critical_points, save_critical_points
    from .plots import plot_critical_points

    cfg = ctx.cfg.critical.replace(env=ctx.cfg.env, layout=ctx.canonical)
    result = find_critical_points(load_policy(ctx.agent("normal")), cfg, seed=ctx.cfg.seed, progress=ctx.progress)
    path = save_critical_points(result, ctx.dir("critical") / "critical_points.npz", agent=ctx.agent("normal"))
    plot_critical_points(result, Path(path).with_suffix(".png"))


def run_partition(ctx: Context) -> None:
    """Sec. 4.3: the extended sets M^ext_0, M^ext_1 from the critical points."""
    if _copy_upstream(ctx, "partition"):
        return
    from .hybrid import partition
    from .hybrid.critical import load_critical_points
    from .hybrid.sets import from_arrays

    critical = load_critical_points(ctx.dir("critical") / "critical_points.npz")
    cfg = ctx.cfg.partition.replace(obstacle_radius=ctx.cfg.env.obstacle_radius)
    built = partition.build(critical["critical_points"], cfg, progress=ctx.progress)
    sets = from_arrays(built["labels"], critical["critical_points"], cfg)
    sets.save(ctx.dir("partition") / "sets.npz", svm=built["svm"], stats=built["stats"],
              source_agent=critical.get("agent"), source_agent_sha256=critical.get("agent_sha256"),
              command="multihyrl reproduce", wall_s=round(built["stats"]["seconds"], 1))


def pi_seeds(cfg: ReproduceConfig, q: int) -> tuple[int, ...]:
    """The PPO seeds of pi_q: seed + 2 `training_seed` + q, then every second one, `pi_seeds` in all."""
    return tuple(cfg.seed + 2 * cfg.training_seed + q + 2 * k for k in range(cfg.pi_seeds))


def pi_dir(ctx: Context, q: int, seed: int) -> Path:
    """Where the pi_q of `seed` trains: `piQ/` for the first seed (so `pi_seeds` = 1 is the chain
    without selection), `piQ/seed-S/` for the others."""
    return ctx.dir(f"pi{q}") if seed == pi_seeds(ctx.cfg, q)[0] else ctx.dir(f"pi{q}") / f"seed-{seed}"


def _run_pi(ctx: Context, q: int) -> None:
    """Sec. 4.4: pi_q from a fresh init on the canonical setting restricted to M^ext_q, among
    partner obstacles (`HybridTraining.clutter`; one training per seed of `pi_seeds`, in turn)."""
    from .hybrid.policies import set_task
    from .hybrid.sets import load, read_sets_sidecar

    training = ctx.cfg.pi0 if q == 0 else ctx.cfg.pi1
    cfg = ctx.ppo(training.ppo)
    sets = ctx.dir("partition") / "sets.npz"
    loaded = load(sets)
    task = set_task(loaded, q, cfg.env, layout=ctx.canonical,
                    critical_start_fraction=training.critical_start_fraction, set_barrier=training.set_barrier,
                    clutter=training.clutter)
    meta = {"mode": q, "set_barrier": training.set_barrier, "critical_start_fraction": training.critical_start_fraction,
            "clutter": training.clutter.to_dict(), "sets_sha256": read_sets_sidecar(sets)["sha256"]}
    for seed in pi_seeds(ctx.cfg, q):
        _train(ctx, f"pi{q}", cfg, seed, here=pi_dir(ctx, q, seed), task=task, snapshot_every=training.snapshot_every,
               extra_meta={"init_from": "none", **meta})
        for k, tune in enumerate(training.fine_tunes):
            _fine_tune(ctx, q, training, tune, cfg, seed, pi_dir(ctx, q, seed) / (f"tune-{k}" if k else ""),
                       pi_dir(ctx, q, seed) / f"tune-{k + 1}", loaded, meta)
        _drop_fine_tunes_beyond(pi_dir(ctx, q, seed), len(training.fine_tunes))


def _drop_fine_tunes_beyond(here: Path, kept: int) -> None:
    """Remove `here/tune-K/` for K > `kept`: fine-tunes of an earlier configuration of a continued run."""
    for tune in fine_tune_dirs(here):
        if int(tune.name.removeprefix("tune-")) > kept:
            shutil.rmtree(tune)


def _fine_tune(ctx: Context, q: int, training: HybridTraining, tune: FineTune, cfg: PPOConfig, seed: int,
               previous: Path, here: Path, sets, meta: dict) -> None:
    """One `FineTune` of pi_q into `here`, from the final weights in `previous`. A run left in `here`
    from other weights (a base run since continued) or with other settings is started over, never
    resumed (`here/init.json` records both)."""
    from .hybrid.policies import set_task
    from .learning.checkpoint import load_agent, read_sidecar

    init_params, _ = load_agent(previous / "agent.npz")
    init_sha256 = read_sidecar(previous / "agent.npz")["params_sha256"]
    marker, started = here / "init.json", {"init_sha256": init_sha256, "fine_tune": _jsonable(dataclasses.asdict(tune))}
    if here.exists() and {k: _read_json(marker).get(k) for k in started} != started:  # a moved run folder resumes
        shutil.rmtree(here)
    here.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({"init_from": str(previous / "agent.npz"), **started}) + "\n")
    task = set_task(sets, q, cfg.env, layout=ctx.canonical, set_barrier=training.set_barrier,
                    critical_start_fraction=training.critical_start_fraction,
                    clutter=training.clutter, far_start_fraction=tune.far_start_fraction,
                    far_start_heading=tune.far_start_heading, pursuit=tune.pursuit,
                    obstacle_margin=tune.obstacle_margin, sway=tune.sway)
    _train(ctx, f"pi{q}", cfg.replace(total_steps=tune.steps), seed + tune.seed_offset, here=here, task=task,
           init_from=init_params, extra_meta={**meta, "init_from": str(previous / "agent.npz"),
                                              "init_sha256": init_sha256, "far_start_fraction": tune.far_start_fraction,
                                              "far_start_heading": tune.far_start_heading,
                                              "pursuit": tune.pursuit.to_dict(),
                                              "obstacle_margin": tune.obstacle_margin,
                                              "sway": tune.sway.to_dict()})


def final_pi(ctx: Context, q: int, seed: int) -> Path:
    """The folder of pi_q's final weights for `seed`: its last fine-tune's, or the base run's."""
    training = ctx.cfg.pi0 if q == 0 else ctx.cfg.pi1
    tunes = len(training.fine_tunes)
    return pi_dir(ctx, q, seed) / f"tune-{tunes}" if tunes else pi_dir(ctx, q, seed)


SELECTION_RULE = "no collision from either start set, then the fewest failures facing p*, then the lowest seeds"
"""`selection_rule` in words, as `select/selection.json` records it."""


def selection_rule(rows: list[dict]) -> dict:
    """The `select` stage's rule over rows {pi0_seed, pi1_seed, collision, facing_failures}
    (collisions summed over both harnesses): pairs without a collision first, then the fewest
    failures from the starts facing p*, then the lowest seeds. Collisions are never traded for
    fewer stalls; the starts facing away only screen for collisions, since most of their failures
    are runs that have not turned round within the horizon (docs/NOTES.md, "Other PPO seeds")."""
    return min(rows, key=lambda r: (r["collision"] > 0, r["facing_failures"], r["pi0_seed"], r["pi1_seed"]))


def run_select(ctx: Context) -> None:
    """With `pi_seeds` > 1: every (pi_0, pi_1) pair of the pi stages' seeds on the `selection`
    layouts, facing p* and facing away (with `away_ics`); `selection_rule` picks one, copied to
    `select/pi0/`, `select/pi1/`."""
    from .report import markdown_table, write_json

    sel = ctx.cfg.selection
    sets = ctx.dir("partition") / "sets.npz"
    pairs = [(s0, s1) for s0 in pi_seeds(ctx.cfg, 0) for s1 in pi_seeds(ctx.cfg, 1)]

    def agent(pair: tuple[int, int]) -> str:
        return _own_hybrid(ctx.cfg, final_pi(ctx, 0, pair[0]) / "agent.npz", final_pi(ctx, 1, pair[1]) / "agent.npz",
                           sets)

    harnesses = {"facing": sel.layouts, **({"away": dataclasses.replace(sel.layouts, ics=sel.away_ics)}
                                            if sel.away_ics else {})}  # "facing" first: the rule reads it
    totals = {h: _random_layouts(ctx, ctx.dir("select") / h, tuple(agent(p) for p in pairs), r)["totals"]
              for h, r in harnesses.items()}
    rows = []
    for pair in pairs:
        per = {h: totals[h][agent(pair)] for h in harnesses}
        rows.append({"pi0_seed": pair[0], "pi1_seed": pair[1],
                     "failures": sum(t["failures"] for t in per.values()),
                     "collision": sum(t["collision"] for t in per.values()),
                     **{f"{h}_{k}": t[k] for h, t in per.items() for k in ("failures", "collision",
                                                                          "failures_without_noise")}})
    chosen = selection_rule(rows)
    here = ctx.dir("select")
    for q, seed in ((0, chosen["pi0_seed"]), (1, chosen["pi1_seed"])):
        (here / f"pi{q}").mkdir(exist_ok=True)
        for name in ("agent.npz", "agent.json"):
            shutil.copy2(final_pi(ctx, q, seed) / name, here / f"pi{q}" / name)
    write_json({"harnesses": {h: dataclasses.asdict(r) for h, r in harnesses.items()}, "rows": rows,
                "chosen": chosen, "rule": SELECTION_RULE}, here / "selection.json")
    (here / "selection.md").write_text(markdown_table(rows) + f"\n\nChosen: pi_0 seed {chosen['pi0_seed']}, "
                                       f"pi_1 seed {chosen['pi1_seed']}.\n")


def _grid(ctx: Context, stage: str, agents: list[str], layout_names: list[str], noise, seed: int, stem: str,
          record: bool = True) -> dict:
    """A paper figure's grid (Figs. 3, 6, 9) from the starts of `experiments.paper_ics`."""
    from .experiments import run_grid

    return run_grid(agents, layout_names, noise, seed=seed, ics=ctx.cfg.experiments.paper_ics, out=ctx.dir(stage),
                    stem=stem, progress=ctx.progress, record=record, env=ctx.eval_env)


def run_fig3(ctx: Context) -> None:
    """Fig. 3: the normal agent on paper-4 without noise and with eps_p = 0.2."""
    _grid(ctx, "fig3", [ctx.agent("normal")], ["paper-4"], [(0.0, 0.0), (0.2, 0.0)], ctx.cfg.seed, "fig3")


def run_fig6(ctx: Context) -> None:
    """Fig. 6 at every supervisor seed of `fig6_seeds`: the normal agent, the pipeline's MultiHyRL
    and the `compare` agents under the paper's four noise settings."""
    from .sim import PAPER_NOISE

    for seed in ctx.cfg.experiments.fig6_seeds:
        _grid(ctx, "fig6", [ctx.agent("normal"), ctx.agent("hybrid"), *compare_of(ctx.cfg)], ["paper-8", "paper-10"],
              PAPER_NOISE, seed, f"fig6-seed{seed}", record=seed == ctx.cfg.experiments.fig6_seeds[0])


def run_fig9(ctx: Context) -> None:
    """App. C.2 / Fig. 9: radii 0.4-0.9 with sets built for the canonical radius."""
    from .sim import PAPER_NOISE

    _grid(ctx, "fig9", [ctx.agent("normal"), ctx.agent("hybrid")], ["radii-varied"], PAPER_NOISE, ctx.cfg.seed,
          "fig9")


def run_fig8(ctx: Context) -> None:
    """App. C.1 / Fig. 8: moving obstacles with a switching set point (the `compare` MultiHyRL agents too)."""
    from . import moving

    x = ctx.cfg.experiments
    agents = (ctx.agent("normal"), ctx.agent("hybrid"),
              *(name for name in compare_of(ctx.cfg) if name.partition(":")[0] in HYBRID_FAMILIES))
    moving.fig8(ctx.dir("fig8"), agents, seed=ctx.cfg.seed, runs=x.fig8_runs,
                progress=ctx.progress, env=ctx.eval_env, cfg=moving.MovingConfig(gif_fps=x.fig8_gif_fps))


def _random_layouts(ctx: Context, here: Path, agents: tuple[str, ...], r: RandomLayoutsConfig) -> dict:
    """`experiments.random_layouts` for `agents` on the layouts `r` draws, into `here`."""
    from .experiments import random_layouts

    return random_layouts(here, agents, seed=ctx.cfg.seed, progress=ctx.progress, n_layouts=r.n_layouts,
                          first_seed=r.first_seed, obstacles=(r.min_obstacles, r.max_obstacles), within=r.within,
                          ics=r.ics, env=ctx.eval_env)


def run_random_layouts(ctx: Context) -> None:
    """Fresh random layouts under the paper's four noise settings (`experiments.random_layouts`)."""
    _random_layouts(ctx, ctx.dir("random_layouts"), (ctx.agent("hybrid"), *compare_of(ctx.cfg)),
                    ctx.cfg.experiments.random_layouts)


def run_random_layouts_away(ctx: Context) -> None:
    """The same fresh random layouts from starts facing away from p* (`random_layouts_away`), over
    `away_horizon_s` seconds."""
    from .config import samples_of
    from .experiments import random_layouts

    r, x = ctx.cfg.experiments.random_layouts_away, ctx.cfg.experiments
    random_layouts(ctx.dir("random_layouts_away"), (ctx.agent("hybrid"), *compare_of(ctx.cfg)), seed=ctx.cfg.seed,
                   progress=ctx.progress, n_layouts=r.n_layouts, first_seed=r.first_seed,
                   obstacles=(r.min_obstacles, r.max_obstacles), within=r.within, ics=r.ics,
                   env=ctx.eval_env.replace(horizon=samples_of(x.away_horizon_s, ctx.cfg.env.dt)))


def run_ctf(ctx: Context) -> None:
    """App. C.3 / Fig. 10: capture the flag, the pipeline's MultiHyRL (blue) against its normal agent
    (red), bases swapped in half of the games; each `compare` MultiHyRL agent too, into `ctf/NAME/`."""
    from .ctf import run_tournament

    x = ctx.cfg.experiments
    blues = {"": ctx.agent("hybrid"), **{name: name for name in compare_of(ctx.cfg)
                                          if name.partition(":")[0] in HYBRID_FAMILIES}}
    for folder, blue in blues.items():
        run_tournament(ctx.dir("ctf") / safe_name(folder), games=x.ctf_games, seconds=x.ctf_seconds,
                       noise=x.ctf_noise, seed=ctx.cfg.seed, swap_bases=True, red=ctx.agent("normal"), blue=blue,
                       progress=ctx.progress)


def safe_name(spec: str) -> str:
    """A folder name for an agent spec (its characters outside [A-Za-z0-9._-] as '_')."""
    import re

    return re.sub(r"[^A-Za-z0-9._-]", "_", spec)


def _final_update(ctx: Context, q: int) -> int:
    return (ctx.cfg.pi0 if q == 0 else ctx.cfg.pi1).ppo.n_updates


def snapshot_pairs(ctx: Context) -> list[tuple[int, int]]:
    """(pi_0's update, pi_1's update) of every pair `pi_curve` evaluates: each update below both
    final ones at which both pi stages kept a snapshot, then the final pair."""
    import re

    found = [{int(m.group(1)) for p in (ctx.dir(f"pi{q}") / "snapshots").glob("agent-u*.npz")
              if (m := re.fullmatch(r"agent-u(\d+)\.npz", p.name))} for q in (0, 1)]
    finals = (_final_update(ctx, 0), _final_update(ctx, 1))
    return [(u, u) for u in sorted(found[0] & found[1]) if u < min(finals)] + [finals]


def run_pi_curve(ctx: Context) -> None:
    """MultiHyRL along training: the pair (pi_0, pi_1) after the same update, for every update both
    pi stages kept a snapshot of, and the final pair, on random layouts of their own seeds, with
    the `compare` agents on the same episodes as reference lines.
    Analysis only: nothing downstream uses it (no selection among snapshots)."""
    from .plots import plot_pi_curve
    from .report import markdown_table, write_json

    r = ctx.cfg.experiments.pi_curve
    sets = ctx.dir("partition") / "sets.npz"

    def policy(q: int, u: int) -> Path:
        final = u == _final_update(ctx, q)
        return ctx.dir(f"pi{q}") / ("agent.npz" if final else f"snapshots/agent-u{u:05d}.npz")

    def agent(pair: tuple[int, int]) -> str:
        return _own_hybrid(ctx.cfg, policy(0, pair[0]), policy(1, pair[1]), sets)

    pairs = snapshot_pairs(ctx)
    compare = compare_of(ctx.cfg)
    totals = _random_layouts(ctx, ctx.dir("pi_curve"), (*(agent(p) for p in pairs), *compare), r)["totals"]
    rows = [{"pi0_update": u0, "pi1_update": u1, "steps": u0 * ctx.cfg.pi0.ppo.rollout_size,
             **totals[agent((u0, u1))]} for u0, u1 in pairs]
    references = [{"agent": name, **totals[name]} for name in compare]
    here = ctx.dir("pi_curve")
    write_json({"layouts": r.n_layouts, "first_seed": r.first_seed, "ics": r.ics, "rows": rows,
                "references": references}, here / "pi_curve.json")
    tables = [markdown_table(rows)] + (["The `compare` agents on the same episodes:", markdown_table(references)]
                                       if references else [])
    (here / "pi_curve.md").write_text("\n\n".join(tables) + "\n")
    plot_pi_curve(rows, here / "pi_curve.png", references)


def run_robustness(ctx: Context) -> None:
    """Beyond the paper: the pipeline's agents (and the ablation) under the adaptive attacks."""
    from . import robustness as R

    x = ctx.cfg.experiments
    agents = (ctx.agent("normal"), ctx.agent("hybrid"), ctx.agent("hybrid:hysteresis=off"), *compare_of(ctx.cfg))
    R.run(ctx.dir("robustness"), R.RobustnessConfig(agents=agents, attacks=x.robustness_attacks,
                                                    layouts=x.robustness_layouts, ics=x.robustness_ics,
                                                    facing=("towards",),
                                                    seed=ctx.cfg.seed, budgets_override=x.robustness_budgets,
                                                    env=ctx.eval_env), progress=ctx.progress)


STAGES: tuple[Stage, ...] = (
    Stage("normal", (), lambda c: (c.seed, c.env, c.normal, *_upstream_key(c, "normal")), run_normal,
          run_normal.__doc__, trains=True, budget=lambda c: c.normal.n_updates),
    Stage("check", ("normal",), lambda c: (c.seed, c.env, c.check_episodes), run_check, run_check.__doc__),
    Stage("critical", ("normal",), lambda c: (c.seed, c.env, c.critical, *_upstream_key(c, "critical")),
          run_critical, run_critical.__doc__),
    Stage("partition", ("critical",), lambda c: (c.env.obstacle_radius, c.partition, *_upstream_key(c, "partition")),
          run_partition,
          run_partition.__doc__),
    Stage("pi0", ("partition",), lambda c: (c.seed, c.env, _training_key(c.pi0), *_seeds_key(c)),
          lambda ctx: _run_pi(ctx, 0), _run_pi.__doc__, trains=True, budget=lambda c: c.pi0.ppo.n_updates),
    Stage("pi1", ("partition",), lambda c: (c.seed, c.env, _training_key(c.pi1), *_seeds_key(c)),
          lambda ctx: _run_pi(ctx, 1),
          _run_pi.__doc__, trains=True, budget=lambda c: c.pi1.ppo.n_updates),
    Stage("select", ("partition", "pi0", "pi1"),
          lambda c: (c.seed, c.env, c.pi_seeds, c.selection, _supervisor_key(c)), run_select, run_select.__doc__),
    Stage("fig3", ("normal",), lambda c: (c.seed, c.env, c.experiments.fig3, *_starts_key(c)), run_fig3,
          run_fig3.__doc__),
    Stage("fig6", ("normal", "partition", "pi0", "pi1", "select"),
          lambda c: (c.env, c.experiments.fig6_seeds, _compare_key(c), _supervisor_key(c), *_starts_key(c)), run_fig6,
          run_fig6.__doc__),
    Stage("fig9", ("normal", "partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.fig9, _supervisor_key(c), *_starts_key(c)), run_fig9,
          run_fig9.__doc__),
    Stage("fig8", ("normal", "partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.fig8_runs, c.experiments.fig8_gif_fps, _supervisor_key(c),
                     *_fig8_compare_key(c)), run_fig8, run_fig8.__doc__),
    Stage("random_layouts", ("partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.random_layouts, _compare_key(c), _supervisor_key(c)),
          run_random_layouts,
          run_random_layouts.__doc__),
    Stage("random_layouts_away", ("partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.random_layouts_away, c.experiments.away_horizon_s, _compare_key(c),
                     _supervisor_key(c)), run_random_layouts_away, run_random_layouts_away.__doc__),
    Stage("ctf", ("normal", "partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.ctf_games, c.experiments.ctf_seconds, c.experiments.ctf_noise,
                     _compare_key(c), _supervisor_key(c)), run_ctf, run_ctf.__doc__),
    Stage("pi_curve", ("partition", "pi0", "pi1"),
          lambda c: (c.seed, c.env, c.experiments.pi_curve, c.pi0.ppo.n_updates, c.pi1.ppo.n_updates,
                     _compare_key(c), _supervisor_key(c)), run_pi_curve,
          run_pi_curve.__doc__),
    Stage("robustness", ("normal", "partition", "pi0", "pi1", "select"),
          lambda c: (c.seed, c.env, c.experiments.robustness_layouts, c.experiments.robustness_attacks,
                     c.experiments.robustness_budgets, c.experiments.robustness_ics, _compare_key(c),
                     _supervisor_key(c)),
          run_robustness, run_robustness.__doc__),
)
STAGE_NAMES = tuple(s.name for s in STAGES)


def _starts_key(cfg: ReproduceConfig) -> tuple[str, ...]:
    """`paper_ics` in the keys of fig3 / fig6 / fig9 only when it is not the paper's starts, so that
    runs made before the field existed stay cached."""
    return () if cfg.experiments.paper_ics == "paper" else (cfg.experiments.paper_ics,)


def _training_key(training: HybridTraining) -> dict:
    """A pi stage's training settings in its key, `fine_tunes` only when there are some and a fine-tune's
    `sway` only when it sways (so a configuration without them keeps the keys of before they existed)."""
    settings = dataclasses.asdict(training)
    if not training.fine_tunes:
        return {k: v for k, v in settings.items() if k != "fine_tunes"}
    for tune, record in zip(training.fine_tunes, settings["fine_tunes"]):
        if tune.sway.fraction == 0:
            del record["sway"]
    return settings


def _seeds_key(cfg: ReproduceConfig) -> tuple:
    """`pi_seeds` in a pi stage's key when it adds seeds and `training_seed` when it is not 0 (so one
    seed keeps the keys of before)."""
    return (((cfg.pi_seeds,) if cfg.pi_seeds > 1 else ())
            + ((("training_seed", cfg.training_seed),) if cfg.training_seed else ()))


def compare_of(cfg: ReproduceConfig) -> tuple[str, ...]:
    """The shipped agents run beside the pipeline's (none with another environment than the paper's),
    MultiHyRL ones with the configured supervisor options, spelled where they differ from the family's
    (`_supervisor_of`)."""
    if cfg.env != PAPER:
        return ()
    return tuple(name + (_supervisor_of(cfg, name).replace(",", ":", 1) if name in HYBRID_FAMILIES else "")
                 for name in cfg.experiments.compare)


def _fig8_compare_key(cfg: ReproduceConfig) -> tuple:
    """The compared MultiHyRL agents in fig8's key, when there are some (so a run without keeps its key)."""
    key = tuple(k for k in _compare_key(cfg) if k[0].partition(":")[0] in HYBRID_FAMILIES)
    return (key,) if key else ()


def _compare_key(cfg: ReproduceConfig) -> tuple:
    """The compared agents in an evaluation stage's key: each spec with the shipped parts its family
    stands for, so that a stage runs again when a name comes to stand for other parts."""
    return tuple((spec, sorted(HYBRID_FAMILIES.get(spec.partition(":")[0], {}).items())) for spec in compare_of(cfg))


def _own_hybrid(cfg: ReproduceConfig, pi0, pi1, sets, extra: str = "") -> str:
    """The `--agent` spec of a MultiHyRL made of the pipeline's own pi_0, pi_1 and sets under the
    configured supervisor: every option that differs from the `hybrid` family's (which the spec
    would otherwise take, e.g. its e_p cap) is spelled out."""
    return f"hybrid:pi0={pi0},pi1={pi1},sets={sets}" + (f",{extra}" if extra else "") + _supervisor_of(cfg, "hybrid")


def _supervisor_of(cfg: ReproduceConfig, family: str | None = None) -> str:
    """The agent-spec parts `,turn_band=RAD,e_p_cap=METRES` of the configured supervisor options
    that differ from the package's defaults, or from an agent family's (`HYBRID_FAMILIES`) when
    given ("" when none differs; the stages' keys hold the values either way, `_supervisor_key`)."""
    x = cfg.experiments
    defaults = {"turn_band": TURN_BAND, "e_p_cap": E_P_CAP,
                **{k: float(v) for k, v in HYBRID_FAMILIES.get(family, {}).items() if k in ("turn_band", "e_p_cap")}}
    return ((f",turn_band={x.turn_band:g}" if x.turn_band != defaults["turn_band"] else "")
            + (f",e_p_cap={x.e_p_cap:g}" if x.e_p_cap != defaults["e_p_cap"] else ""))


def _supervisor_key(cfg: ReproduceConfig):
    """The supervisor options in an evaluation stage's key (the turn band alone while the cap is 0,
    so that keys made before the cap existed stay valid)."""
    x = cfg.experiments
    return x.turn_band if x.e_p_cap == 0 else (x.turn_band, x.e_p_cap)


def _enabled(stage: Stage, cfg: ReproduceConfig) -> bool:
    x = cfg.experiments
    return {"fig3": x.fig3, "fig9": x.fig9, "fig8": x.fig8_runs > 0, "fig6": bool(x.fig6_seeds),
            "select": cfg.pi_seeds > 1,
            "random_layouts": x.random_layouts.n_layouts > 0, "pi_curve": x.pi_curve.n_layouts > 0,
            "random_layouts_away": x.random_layouts_away.n_layouts > 0, "ctf": x.ctf_games > 0,
            "robustness": bool(x.robustness_attacks),
            }.get(stage.name, True)


# ----------------------------------------------------------------------------- cache
def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


_NOT_OUTPUTS = ("stage.json", "running.json", ".lock")


def output_hashes(here: Path) -> dict[str, str]:
    """SHA-256 of every file a stage wrote, checkpoints excluded (they are how it got there)."""
    files = sorted(p for p in here.rglob("*") if p.is_file() and p.name not in _NOT_OUTPUTS
                   and "checkpoint" not in p.relative_to(here).parts)
    return {str(p.relative_to(here)): file_sha256(p) for p in files}


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    if isinstance(obj, (tuple, list)):
        return [_jsonable(o) for o in obj]
    return obj


def _continued_settings(obj):
    """`obj` (JSON-like) without what a training run continues across: every PPO budget (`total_steps`)
    and a pi stage's `fine_tunes` (each fine-tune keeps its settings in its own folder, `_fine_tune`)."""
    if isinstance(obj, dict):
        return {k: _continued_settings(v) for k, v in obj.items() if k not in ("total_steps", "fine_tunes")}
    if isinstance(obj, list):
        return [_continued_settings(v) for v in obj]
    return obj


def stage_key(stage: Stage, cfg: ReproduceConfig, input_digests: dict[str, str], budget: bool = True) -> str:
    """What a stage's result depends on: its settings, its inputs' outputs, the package version.
    `budget=False`: the same without the PPO budgets (`total_steps`) and fine-tunes, the key of a
    training that a larger budget or other fine-tunes continue (`run_stage`)."""
    settings = _jsonable(stage.settings(cfg))
    body = {"stage": stage.name, "settings": settings if budget else _continued_settings(json.loads(
        json.dumps(settings, default=str))), "inputs": input_digests, "version": __version__}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def outputs_digest(record: dict) -> str:
    return hashlib.sha256(json.dumps(record["outputs"], sort_keys=True).encode()).hexdigest()


def cached_record(here: Path, key: str) -> dict | None:
    """The stage's `stage.json` if it was made with `key` and its files are unchanged."""
    path = here / "stage.json"
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except ValueError:
        return None
    if record.get("key") != key or output_hashes(here) != record.get("outputs"):
        return None
    return record


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True))
    os.replace(tmp, path)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


def continued_update(here: Path, continues: str, updates: int) -> int | None:
    """The checkpointed update a training with a raised budget continues from: the folder's last
    run (`running.json`, else `stage.json`) had the same key but for `total_steps`, and its
    checkpoint is at most `updates` (the new budget) far. None: nothing to continue."""
    earlier = _read_json(here / "running.json") or _read_json(here / "stage.json")
    if not continues or earlier.get("continues") != continues:
        return None
    done = [_read_json(here / "checkpoint" / name).get("update") for name in ("run.json", "run.json.next")]
    done = [d for d in done if isinstance(d, int)]
    return max(done) if done and max(done) <= updates else None


def earlier_parts_seconds(here: Path, running: dict) -> float:
    """Wall time of the earlier parts of a stage resumed in `here`, from its `running.json`: what the
    parts before the last had counted, plus the last one's, from its start to the newest file it wrote
    (a killed part records no end; a training stage writes its checkpoint and curve every
    `checkpoint_every` updates)."""
    try:
        started = datetime.datetime.strptime(running["started"], "%Y-%m-%dT%H:%M:%S%z").timestamp()
    except (KeyError, TypeError, ValueError):
        return float(running.get("earlier_parts_seconds", 0.0))
    written = [p.stat().st_mtime for p in here.rglob("*") if p.is_file() and p.name != "running.json"]
    return float(running.get("earlier_parts_seconds", 0.0)) + max([0.0] + [t - started for t in written])


def continued_run_seconds(here: Path) -> float:
    """Wall time of the run a continued training carries on in `here` (a raised budget, or fine-tunes
    added after a finished base run): its record's seconds, or a killed run's parts, plus whatever that
    run had itself continued."""
    if running := _read_json(here / "running.json"):
        return earlier_parts_seconds(here, running) + float(running.get("continued_run_seconds", 0.0))
    record = _read_json(here / "stage.json")
    return float(record.get("seconds", 0.0)) + float(record.get("continued_run_seconds", 0.0))


def run_stage(stage: Stage, ctx: Context, key: str, force: bool = False,
              note: dict | None = None, continues: str = "") -> tuple[dict, bool]:
    """Run `stage` unless cached; returns (its record, whether it ran). `note` goes into the record.
    `continues`: a training stage's key without its budget; when the folder's last run had the
    same one, a raised budget continues that run from its checkpoint instead of starting over
    (exact: PPO's updates do not depend on `total_steps`)."""
    here = ctx.dir(stage.name)
    if not force and (record := cached_record(here, key)) is not None:
        return record, False
    running = here / "running.json"
    earlier = _read_json(running)
    same_run = earlier.get("key") == key and not force
    if same_run:  # a resumed run keeps what it continued from, and the time its earlier parts took
        since = {k: v for k, v in earlier.items() if k in ("continued_from_update", "continued_run_seconds")}
        since["earlier_parts_seconds"] = round(earlier_parts_seconds(here, earlier), 1)
    else:
        start = None if force or stage.budget is None else continued_update(here, continues, stage.budget(ctx.cfg))
        since = {} if start is None else {"continued_from_update": start,
                                          "continued_run_seconds": round(continued_run_seconds(here), 1)}
        if here.exists() and start is None:
            shutil.rmtree(here)
    here.mkdir(parents=True, exist_ok=True)
    _write_json(running, {"key": key, "continues": continues, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                          **since})
    t0 = time.perf_counter()
    stage.run(ctx)
    seconds = time.perf_counter() - t0 + since.get("earlier_parts_seconds", 0.0)
    record = {"stage": stage.name, "key": key, "continues": continues, "seconds": round(seconds, 1),
              "resumed": same_run, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "outputs": output_hashes(here),
              **since, **(note or {})}
    _write_json(here / "stage.json", record)
    running.unlink()
    return record, True


def _batches(cfg: ReproduceConfig, until: str | None) -> list[list[Stage]]:
    """The enabled stages up to `until`, in order, in groups run at once: consecutive training
    stages none of which reads another's output, at most `cfg.side_by_side` per group."""
    batches: list[list[Stage]] = []
    for stage in STAGES:
        if _enabled(stage, cfg):
            last = batches[-1] if batches else []
            if (stage.trains and last and all(s.trains for s in last) and len(last) < cfg.side_by_side
                    and not set(stage.inputs) & {s.name for s in last}):
                last.append(stage)
            else:
                batches.append([stage])
        if stage.name == until:
            break
    return batches


def run_side_by_side(jobs: list[StageJob], ctx: Context, log=print) -> list[tuple[dict, bool]]:
    """`run_stage` for each job in its own thread: PPO trainings overlap well on
    2 cores (one run keeps about 1.5 busy). Each training computes exactly what it would alone.
    SIGTERM / SIGHUP / Ctrl-C stop every one after its current update, checkpoint saved. A stage
    that fails is logged at once; the others go on (a rerun resumes the failed one from its last
    checkpoint), and its error is raised when they are done."""
    import signal
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    from .learning.train import StopSignals

    stop = StopSignals()
    shared = dataclasses.replace(ctx, stop=stop)
    names = [job.stage.name for job in jobs]
    with stop, ThreadPoolExecutor(len(jobs), thread_name_prefix="reproduce") as pool:
        futures = [pool.submit(run_stage, job.stage, shared, job.key, job.force,
                               {"side_by_side": [n for n in names if n != job.stage.name]}, job.continues)
                   for job in jobs]
        try:
            pending, name_of = set(futures), dict(zip(futures, names))
            while pending:
                done, pending = wait(pending, return_when=FIRST_EXCEPTION)
                for f in done:
                    if (exc := f.exception()) is not None:
                        what = "stopped" if isinstance(exc, TrainingInterrupted) else "failed"
                        log(f"[reproduce] {name_of[f]}: {what} ({type(exc).__name__}: {exc}); "
                            f"{', '.join(name_of[p] for p in pending) or 'nothing'} still running")
        except KeyboardInterrupt:
            stop.signum = signal.SIGINT
            wait(futures)
            raise
    return [f.result() for f in futures]  # the first failure, if any, is raised here


def reproduce(out: str | Path, cfg: ReproduceConfig, *, start_from: str | None = None, until: str | None = None,
              progress: bool = True, log=print) -> dict:
    """Run every stage in order (cached; `start_from` reruns a stage and every stage that reads
    its outputs, `until` stops after a stage), then write `report.md` and `provenance.json` under `out`."""
    for option, name in (("--from", start_from), ("--until", until)):
        if name is not None and name not in STAGE_NAMES:
            raise MultiHyRLError(f"{option}: no stage '{name}' (stages: {', '.join(STAGE_NAMES)})")
    if cfg.side_by_side < 1:
        raise MultiHyRLError(f"side_by_side must be at least 1 (got {cfg.side_by_side})")
    if cfg.pi_seeds < 1:
        raise MultiHyRLError(f"pi_seeds must be at least 1 (got {cfg.pi_seeds})")
    if cfg.seeds:
        raise MultiHyRLError("a configuration with `seeds` is a seed study: run it with `multihyrl.study.run_study`")
    from .files import folder_lock

    with folder_lock(out, "multihyrl reproduce"):
        return _reproduce(Path(out), cfg, start_from=start_from, until=until, progress=progress, log=log)


def _reproduce(out: Path, cfg: ReproduceConfig, *, start_from: str | None, until: str | None, progress: bool,
               log) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", cfg.to_json())
    ctx = Context(cfg, out, progress)
    by_name = {s.name: s for s in STAGES}
    digests: dict[str, str] = {}
    records: dict[str, dict] = {}
    forced: set[str] = set()
    t0 = time.perf_counter()
    for batch in _batches(cfg, until):
        jobs = []
        for stage in batch:
            force = stage.name == start_from or any(i in forced for i in stage.inputs)
            inputs = {i: digests[i] for i in stage.inputs if i in digests or _enabled(by_name[i], cfg)}
            jobs.append(StageJob(stage, stage_key(stage, cfg, inputs), force,
                                 stage_key(stage, cfg, inputs, budget=False) if stage.budget else ""))
            log(f"[reproduce] {stage.name}: {stage.doc.splitlines()[0]}")
        if len(jobs) > 1:
            results = run_side_by_side(jobs, ctx, log)
        else:
            job = jobs[0]
            results = [run_stage(job.stage, ctx, job.key, job.force, continues=job.continues)]
        for job, (record, ran) in zip(jobs, results):
            name = job.stage.name
            if ran and job.force:
                forced.add(name)
            log(f"[reproduce] {name}: " + (f"done in {record['seconds']:.1f} s" if ran else "cached"))
            records[name] = {**record, "ran": ran}
            digests[name] = outputs_digest(record)
    seconds = time.perf_counter() - t0
    provenance = write_provenance(out, cfg, records, seconds)

    report = write_report(out, cfg, records)
    log(f"[reproduce] wrote {report} and {provenance} ({seconds:.1f} s)")
    return {"report": str(report), "provenance": str(provenance), "seconds": seconds, "stages": records}


def write_provenance(out: Path, cfg: ReproduceConfig, records: dict[str, dict], seconds: float) -> Path:
    """`provenance.json`: commit, configuration, per-stage keys, inputs, outputs and times, machine."""
    import jax

    from .learning.checkpoint import cpu_model, git_commit

    by_name = {s.name: s for s in STAGES}
    doc = {"format": FORMAT, "version": __version__, "git_commit": git_commit(), "config": cfg.to_json(),
           "command": " ".join(["multihyrl", *sys.argv[1:]]) if sys.argv and sys.argv[0].endswith("multihyrl") else "",
           "machine": {"platform": platform.platform(), "cpu_model": cpu_model(), "python": platform.python_version(),
                       "cpus": os.cpu_count(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]},
           "seconds": round(seconds, 1),
           "stages": {name: {"inputs": {i: outputs_digest(records[i]) for i in by_name[name].inputs if i in records},
                             "side_by_side": r.get("side_by_side", []),
                             **{k: r[k] for k in ("key", "seconds", "ran", "resumed", "finished", "outputs")}}
                      for name, r in records.items()}}
    path = out / "provenance.json"
    _write_json(path, doc)
    return path
