"""The `multihyrl` command: argument parsing and dispatch only. Every subcommand is documented
in docs/CLI.md and by `--help`; the work is done by the modules each command names.

Bad input ends in one message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import warnings
from pathlib import Path

from .config import samples_of
from .errors import MultiHyRLError, TrainingInterrupted
from .parsing import (
    FRACTION,
    GRID_SIDE,
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    check_config,
    noise_budget,
    numbers,
    seed_list_arg,
)
from .types import ADVERSARY_KINDS

CACHE_ENV = "MULTIHYRL_COMPILATION_CACHE"


def compilation_cache_dir(environ) -> str | None:
    """Where the CLI keeps JAX's persistent compilation cache, or None for no cache.

    `MULTIHYRL_COMPILATION_CACHE` names the folder (`off` disables it); a `JAX_COMPILATION_CACHE_DIR`
    the user set already wins (JAX reads it itself); the default is `$XDG_CACHE_HOME/multihyrl/jax`
    (`~/.cache/multihyrl/jax`). A cached program is the same XLA executable, so results do not change;
    a rerun skips the compilation (about 12 of the 30 s of `experiment fig6`, docs/RESULTS.md). Every
    program is kept, however fast it compiled (`CACHE_MIN_COMPILE_SECONDS`): the ~140 small ones that a
    training's set-up runs op by op take ~8 s to compile and a few milliseconds to load.
    """
    choice = environ.get(CACHE_ENV, "").strip()
    if choice.lower() in ("off", "0", "none", "false") or environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    if choice:
        return str(Path(choice).expanduser())
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "multihyrl" / "jax")


CACHE_MIN_COMPILE_SECONDS = 0.0
"""The CLI's cache keeps programs that compiled in at least this long (JAX's default is 1 s)."""


def _enable_compilation_cache() -> None:
    path = compilation_cache_dir(os.environ)
    if path is not None:
        import jax

        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)


def _command_line() -> str:
    """The command as typed, for artefact sidecars: from the `multihyrl` script or `python -m multihyrl(.cli)`,
    written as `multihyrl ...` ('' when `main` was called from Python, whose arguments are not `sys.argv`)."""
    from_cli = sys.argv and (sys.argv[0].endswith("multihyrl") or
                             Path(sys.argv[0]).parts[-2:] in (("multihyrl", "cli.py"), ("multihyrl", "__main__.py")))
    return "multihyrl " + " ".join(sys.argv[1:]) if from_cli else ""


def print_json(data: dict, path: str | None) -> None:
    """Print `data` as JSON and, with a path, also write it there."""
    from .report import write_json

    if path:
        write_json(data, path, indent=2)
    print(json.dumps(data, indent=2, allow_nan=False))


def _load_layout(spec: str):
    """One layout: a name, a file, or `GROUP/NAME` of a shipped group (`agents.shipped_layout`)."""
    from . import layouts
    from .agents import shipped_layout

    layout = layouts.load(shipped_layout(spec))
    for v in layouts.check(layout):
        warnings.warn(f"layout '{layout.name}' relaxes {v}", stacklevel=2)
    return layout


def _setpoint(args, layout) -> tuple[float, float]:
    """--setpoint (default: the layout's), inside the world and outside every obstacle."""
    from .layouts import check_setpoint

    if not args.setpoint:
        return tuple(float(v) for v in layout.setpoint)
    return tuple(float(v) for v in check_setpoint(layout, numbers(args.setpoint, 2, "--setpoint")))


def _start(args, layout):
    """--start X,Y[,THETA] (default heading: towards p*) as (1, 3), inside the world and outside every obstacle."""
    from .sim.ics import free, single

    start = single(layout.setpoint, numbers(args.start, (2, 3), "--start"))
    if not free(layout, start)[0]:
        raise MultiHyRLError(f"--start {args.start}: outside the world or inside an obstacle of '{layout.name}'")
    return start


def _noise(args, default=None) -> list[tuple[float, ...]]:
    """--noise EPS_P,EPS_XI settings (repeatable): finite magnitudes >= 0."""
    from .sim import PAPER_NOISE

    if not args.noise:
        return list(PAPER_NOISE if default is None else default)
    return [noise_budget(n, "--noise") for n in args.noise]


# ---------------------------------------------------------------------------------- layout
def cmd_layout_list(args) -> None:
    from . import layouts
    from .plots import plural

    for name in layouts.names():
        layout = layouts.load(name)
        relaxed = f"  relaxes {', '.join(layout.relaxes)}" if layout.relaxes else ""
        x, y = (float(v) for v in layout.setpoint)
        print(f"{name:14s} {plural(layout.n_obstacles, 'obstacle'):12s}  p* = ({x:g}, {y:g}){relaxed}")


def cmd_layout_validate(args) -> None:
    from . import layouts
    from .agents import shipped_layout

    layout = layouts.load(shipped_layout(args.layout), strict=False)
    setpoint = _setpoint(args, layout)
    violations = layouts.validate(layout, setpoint)
    if not violations:
        print(f"layout '{layout.name}': OK ({layout.n_obstacles} obstacles satisfy O1-O3)")
        return
    for v in violations:
        tag = "relaxed" if v.prop in layout.relaxes else "VIOLATED"
        print(f"{tag:8s} {v}")
    if any(v.prop not in layout.relaxes for v in violations):
        raise MultiHyRLError(f"layout '{layout.name}' violates properties it does not declare relaxed")


def cmd_layout_show(args) -> None:
    import numpy as np

    from .layouts import pose_facing_obstacle
    from .plots import plot_layout

    layout = _load_layout(args.layout)
    setpoint = _setpoint(args, layout)
    if args.pose:
        x, y, theta = numbers(args.pose, 3, "--pose")
        pose = (np.array([x, y]), theta)
    else:
        pose = pose_facing_obstacle(layout, setpoint)
    print(f"wrote {plot_layout(layout, setpoint, pose, args.out)}")


def cmd_layout_random(args) -> None:
    from . import layouts

    layout = layouts.random_layout(args.seed, args.obstacles, radius=args.radius, extent=args.extent,
                                   within=args.within)
    data = layout.to_dict()
    if args.out:
        Path(args.out).write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {args.out}")
    else:
        print(json.dumps(data, indent=2))


# ----------------------------------------------------------------------------------- train
def _ppo_config(args):
    from .config import config_from_dict
    from .learning.ppo import PRESETS, PPOConfig

    if args.config in PRESETS:
        cfg = PRESETS[args.config]
    else:
        try:
            cfg = config_from_dict(PPOConfig, json.loads(Path(args.config).read_text()))
        except OSError as exc:
            raise MultiHyRLError(f"--config: not a preset ({sorted(PRESETS)}) and not readable: "
                                 f"{exc.strerror}") from None
        except (ValueError, TypeError) as exc:
            raise MultiHyRLError(f"--config '{args.config}': not a valid PPO config ({exc})") from None
    cfg = cfg.with_overrides(args.set or [])
    if args.steps is not None:
        cfg = cfg.replace(total_steps=args.steps)
    check_config(cfg, "train")
    if cfg.rollout_size % cfg.minibatch_size:
        raise MultiHyRLError(f"n_envs * n_steps = {cfg.rollout_size} is not a multiple of minibatch_size = "
                             f"{cfg.minibatch_size}")
    return cfg


def _train(args, cfg, **kwargs) -> None:
    from .files import refuse_if_locked
    from .learning.train import run_training

    refuse_if_locked(args.out)
    rounded = "" if cfg.total_steps % cfg.rollout_size == 0 else (
        f" (total_steps = {cfg.total_steps:,} rounded up to whole rollouts)")
    print(f"training {cfg.n_updates:,} PPO update(s) of {cfg.n_envs} x {cfg.n_steps} = "
          f"{cfg.n_updates * cfg.rollout_size:,} env steps{rounded}", file=sys.stderr)
    options = dict(resume=args.resume, checkpoint_every=args.checkpoint_every, snapshot_every=args.snapshot_every,
                   command=_command_line(), progress=not args.no_progress, **kwargs)
    seeds = _vmapped_seeds(args)
    if seeds is None:
        path = run_training(cfg, args.seed, args.out, **options)
        print(f"wrote {path} (curve: {Path(args.out) / 'curve.png'})")
        return
    from .learning.multi_seed import run_training_seeds

    print(f"{len(seeds)} seed(s) ({', '.join(map(str, seeds))}) vmapped in one program", file=sys.stderr)
    paths = run_training_seeds(cfg, seeds, args.out, **options)
    print(f"wrote {', '.join(map(str, paths))} (curves: {Path(args.out) / 'seed-S' / 'curve.png'})")


def _vmapped_seeds(args) -> tuple[int, ...] | None:
    """The seeds `train normal|hybrid --vmap` trains together (`--seeds`, default `--seed`), or None
    for a single-seed run; `--seeds` of one seed without `--vmap` is that `--seed`. Several seeds
    without `--vmap` are refused: on a CPU, separate processes train them faster."""
    if args.vmap:
        return args.seeds or (args.seed,)
    if args.seeds and len(args.seeds) > 1:
        raise MultiHyRLError(f"--seeds {','.join(map(str, args.seeds))}: several seeds train together only with "
                             f"--vmap (one jitted program, for accelerators); on a CPU separate processes are faster: "
                             f"one `multihyrl train` per --seed, or the seed study of `multihyrl reproduce --seeds`")
    if args.seeds:
        args.seed = args.seeds[0]
    return None


def cmd_train_normal(args) -> None:
    _vmapped_seeds(args)  # refused before any work
    _train(args, _ppo_config(args), name="normal")


def cmd_train_hybrid(args) -> None:
    from .artifacts import agent_path
    from .hybrid.policies import Clutter, Pursuit, Sway, set_task
    from .hybrid.sets import load, read_sets_sidecar
    from .learning.checkpoint import load_agent

    _vmapped_seeds(args)  # refused before any work
    # --init none: orthogonal init from --seed; footnote 8 makes the normal agent's parameters
    # optional, and the authors' released pi_q are uncorrelated with their normal agent
    cfg = _ppo_config(args)
    if cfg.layout != "canonical":
        raise MultiHyRLError(f"train hybrid: pi_q trains in the canonical setting (Sec. 4.4), not on layout "
                             f"'{cfg.layout}'; use --clutter for extra obstacles (docs/METHOD.md §12.3)")
    init_params, init_info = (None, {}) if args.init == "none" else load_agent(agent_path(args.init))
    clutter = Clutter(max_partners=args.clutter)
    try:
        pursuit = Pursuit(fraction=args.pursuit_fraction, max_speed=args.pursuit_speed)
        sway = Sway(fraction=args.sway_fraction, max_amplitude=args.sway_amplitude)
    except ValueError as err:
        raise MultiHyRLError(f"train hybrid: {err}") from None
    if pursuit.fraction > 0 and args.set_barrier != "inside":
        raise MultiHyRLError("train hybrid: --pursuit-fraction needs --set-barrier inside (docs/METHOD.md §12.5)")
    if sway.fraction > 0 and args.set_barrier != "inside":
        raise MultiHyRLError("train hybrid: --sway-fraction needs --set-barrier inside (docs/METHOD.md §12.8)")
    task = set_task(load(args.sets), args.mode, cfg.env, critical_start_fraction=args.critical_start_fraction,
                    set_barrier=args.set_barrier, clutter=clutter, far_start_fraction=args.far_start_fraction,
                    far_start_heading=args.far_start_heading, pursuit=pursuit, world_barrier=args.world_barrier,
                    obstacle_margin=args.obstacle_margin, sway=sway)
    _train(args, cfg, task=task, init_from=init_params, name=f"pi{args.mode}",
           extra_meta={"init_from": str(args.init), "init_sha256": init_info.get("params_sha256"),
                       "sets": str(args.sets or "shipped"), "sets_sha256": read_sets_sidecar(args.sets)["sha256"],
                       "mode": args.mode, "critical_start_fraction": args.critical_start_fraction,
                       "set_barrier": args.set_barrier, "clutter": clutter.to_dict(),
                       "far_start_fraction": args.far_start_fraction, "far_start_heading": args.far_start_heading,
                       "pursuit": pursuit.to_dict(), "world_barrier": args.world_barrier,
                       "obstacle_margin": args.obstacle_margin, "sway": sway.to_dict()})


def cmd_train_adversary(args) -> None:
    from .adversary import AdversaryConfig, trainer
    from .agents import make_controller
    from .files import refuse_if_locked
    from .learning.train import drive

    refuse_if_locked(args.out)
    cfg = AdversaryConfig(victim=args.victim, kind=args.kind, eps_p=args.eps_p, eps_xi=args.eps_xi)
    cfg = cfg.with_overrides((args.set or []) + ([f"total_steps={args.steps}"] if args.steps else []))
    print(f"training a {cfg.kind} adversary against '{cfg.victim}' at (eps_p, eps_xi) = "
          f"({cfg.eps_p:g}, {cfg.eps_xi:g}): "
          f"{cfg.n_updates:,} PPO update(s) of {cfg.episodes} episodes x {cfg.horizon} samples = "
          f"{cfg.n_updates * cfg.rollout_size:,} samples", file=sys.stderr)
    path = drive(trainer(cfg, make_controller(cfg.victim)), args.seed, args.out, resume=args.resume,
                 checkpoint_every=args.checkpoint_every, snapshot_every=args.snapshot_every,
                 name=f"adversary-{cfg.victim}", command=_command_line(), progress=not args.no_progress)
    print(f"wrote {path} (curve: {Path(args.out) / 'curve.png'}); use it with --attack learned:{args.out}")


def cmd_check_normal(args) -> None:
    from .artifacts import load_policy
    from .learning.check import canonical_check

    result = canonical_check(load_policy(args.agent), episodes=args.episodes, seed=args.seed)
    result["agent"] = str(args.agent)
    print_json(result, args.json)


# -------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args) -> None:
    import time

    from .agents import make_controller, parse_attack
    from .layouts import SetpointSchedule
    from .plots import plot_evaluations
    from .report import write_json
    from .sim import SimConfig, SquareWave, evaluate, outcome_table
    from .sim.ics import for_layout

    layout = _load_layout(args.layout)
    setpoint = _setpoint(args, layout)
    schedule = layout.schedule() if not args.setpoint else SetpointSchedule.fixed(setpoint)
    if args.attack and args.noise:
        raise MultiHyRLError("give --noise (the square wave) or --attack, not both")
    replay = _replay(args, layout)
    if replay is not None:
        groups, starts = [[replay.attack]], replay.starts
    else:
        groups = [parse_attack(a, layout, schedule) for a in args.attack] if args.attack else [
            [SquareWave(*n) for n in _noise(args)]]
        starts = for_layout(args.ics, layout, setpoint)
    controller = make_controller(args.agent)
    cfg = SimConfig(record_trajectory=bool(args.plot), substeps=args.substeps)
    episodes = len(starts) * sum(len(g) for g in groups)
    if not args.no_progress:
        print(f"evaluate: {episodes} episodes of {args.agent} on {layout.name}, one compiled call per attack "
              "kind...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    evaluations = [evaluate(controller, layout, g, starts, seed=args.seed, agent=args.agent, setpoint=schedule,
                            cfg=cfg) for g in groups]
    if replay is not None and replay.index is not None:
        evaluations = [ev.only_start(replay.index) for ev in evaluations]
    for ev in evaluations:
        print(outcome_table(ev), file=sys.stderr)
    print(f"{episodes} episodes in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if args.plot:
        print(f"wrote {plot_evaluations(evaluations, args.plot)}", file=sys.stderr)
    docs = [ev.to_json(episodes=bool(args.json)) for ev in evaluations]
    doc = {**docs[0], "settings": [s for d in docs for s in d["settings"]]}
    if args.json:
        print(f"wrote {write_json(doc, args.json)}", file=sys.stderr)
    else:
        print(json.dumps(doc, indent=1))


def _replay(args, layout):
    """The `falsify.ReplayFile` of `--attack replay:FILE[:INDEX]` (then the only attack, with the file's
    starts: no --ics or --start), or None."""
    attacks = args.attack if isinstance(args.attack, list) else [args.attack] if args.attack else []
    specs = [a for a in attacks if a.partition(":")[0] == "replay"]
    if not specs:
        return None
    if len(attacks) > 1:
        raise MultiHyRLError("--attack replay:FILE carries its own starts: give it as the only --attack")
    if getattr(args, "ics", "paper") != "paper" or getattr(args, "start", None):
        raise MultiHyRLError("--attack replay:FILE carries its own starts: leave out --ics / --start")
    from .sim.falsify import replay_spec

    return replay_spec(specs[0], layout, args.seed)


def cmd_falsify(args) -> None:
    from tqdm import tqdm

    from .agents import make_controller
    from .report import write_json
    from .sim.falsify import FalsifyConfig, falsify, finished_falsification, minimal_budget, write_counterexamples
    from .sim.ics import for_layout

    layout = _load_layout(args.layout)
    eps_p, eps_xi = noise_budget(f"{args.eps_p},{args.eps_xi}", "--eps-p, --eps-xi")
    grid = numbers(args.min_budget, len(args.min_budget.split(",")), "--min-budget", minimum=0.0) \
        if args.min_budget else None
    if grid is not None and (any(b <= a for a, b in zip(grid, grid[1:])) or grid[0] <= 0):
        raise MultiHyRLError(f"--min-budget {args.min_budget}: increasing positive budgets, e.g. 0.05,0.1,0.2,0.3")
    cfg = FalsifyConfig.for_budget(args.budget, args.population, eps_p=eps_p, eps_xi=eps_xi,
                                   segments=args.segments, restarts=args.restarts, seed=args.seed,
                                   adaptive=tuple(k.strip() for k in args.adaptive.split(",")))
    starts = for_layout(args.ics, layout)
    controller = make_controller(args.agent)
    steps = (len(cfg.adaptive) + cfg.iterations) * (len(grid) if grid else 1)
    bar = tqdm(total=steps, desc="falsify", unit="step", disable=args.no_progress)

    def progress(step, falsified):
        bar.update()
        bar.set_postfix_str(f"{falsified} falsified")

    if grid:
        def written(run):  # each budget's files as soon as its search ends
            if args.out:
                here = Path(args.out) / f"eps-{run.config.eps_p:g}"
                write_counterexamples(run, here / "counterexamples.npz")
                write_json({"command": _command_line(), **run.summary()}, here / "falsify.json")

        def finished(config, left):  # a budget an interrupted run already searched, by its record
            record = Path(args.out) / f"eps-{config.eps_p:g}" / "falsify.json" if args.out else None
            return finished_falsification(record, args.agent, layout.name, config, left) if record else None

        found = minimal_budget(controller, layout, starts, grid, cfg, agent=args.agent, progress=progress,
                               on_run=written, finished=finished)
        bar.close()
        summary = {"command": _command_line(), **found.summary()}
        if args.out:
            write_json(summary, Path(args.out) / "minimal_budget.json")
        median = summary["median_minimal_eps_p"]
        print(f"broken {summary['broken']} of {summary['starts']} starts within eps_p {grid[-1]:g} (median minimal "
              f"eps_p {'above the grid' if median is None else f'{median:g}'}) in {summary['seconds']} s",
              file=sys.stderr)
        print_json(summary, args.json)
        return
    result = falsify(controller, layout, starts, cfg, agent=args.agent, progress=progress)
    bar.close()
    summary = {"command": _command_line(), **result.summary()}
    if args.out:
        path = write_counterexamples(result, Path(args.out) / "counterexamples.npz")
        summary["replay"] = f"replay:{path}"
        write_json(summary, Path(args.out) / "falsify.json")
        print(f"wrote {path} (evaluate --layout {args.layout} --agent {args.agent} --seed {args.seed} "
              f"--attack replay:{path})", file=sys.stderr)
    print(f"falsified {summary['falsified']} of {summary['starts']} starts in {summary['seconds']} s "
          f"({summary['rollouts_per_start']:.0f} rollouts per start)", file=sys.stderr)
    print_json(summary, args.json)


def cmd_arc(args) -> None:
    from .agents import make_controller
    from .hybrid.supervisor import HybridController
    from .plots import plot_hybrid_arc
    from .sim import SimConfig, SquareWave, evaluate
    layout = _load_layout(args.layout)
    start = _start(args, layout)
    controller = make_controller(args.agent)
    if not isinstance(controller, HybridController):
        raise MultiHyRLError(f"--agent {args.agent}: an arc plot needs a hybrid agent (hybrid, authors-hybrid)")
    ev = evaluate(controller, layout, [SquareWave(*numbers(args.noise, 2, "--noise", minimum=0.0))], start,
                  seed=args.seed, agent=args.agent, cfg=SimConfig(record_trajectory=True))
    print(f"wrote {plot_hybrid_arc(ev, args.out)}")


def cmd_animate(args) -> None:
    import time

    import numpy as np

    from .agents import make_controller
    from .animate import FrameDrawer, focused_set_masks, frame_samples, tracks_from, write_animation
    from .plots import attack_text, view_extent
    from .sim import SimConfig, SquareWave, evaluate

    if Path(args.out).suffix.lower() not in (".gif", ".mp4"):
        raise MultiHyRLError(f"--out {args.out}: an animation is a .gif or an .mp4 file")
    layout = _load_layout(args.layout)
    from .agents import parse_attack

    if args.noise is not None and args.attack:
        raise MultiHyRLError("give --noise (the square wave) or --attack, not both")
    replay = _replay(args, layout)
    if replay is not None and replay.index is None:
        if len(replay.starts) != 1:
            raise MultiHyRLError(f"--attack {args.attack}: an animation shows one start; pick it with "
                                 f"replay:FILE:INDEX (0 to {len(replay.starts) - 1})")
        replay = dataclasses.replace(replay, index=0)
    if replay is None and not args.start:
        raise MultiHyRLError("--start X,Y[,THETA] is required (except with --attack replay:FILE:INDEX)")
    start = replay.starts if replay is not None else _start(args, layout)
    noise = noise_budget(args.noise or "0,0", "--noise")
    attacks = [replay.attack] if replay is not None else (
        parse_attack(args.attack, layout) if args.attack else [SquareWave(*noise)])
    if len(attacks) != 1:
        raise MultiHyRLError(f"--attack {args.attack}: an animation shows one attack setting (bias has several)")
    cfg = SimConfig(horizon=samples_of(args.seconds), record_trajectory=True,
                    stop_at_setpoint=not layout.setpoint_cycle)
    t0 = time.perf_counter()
    agents = args.agent or ["normal", "hybrid"]
    runs = [evaluate(make_controller(a), layout, attacks, start, seed=args.seed, agent=a, cfg=cfg) for a in agents]
    if replay is not None:
        runs = [ev.only_start(replay.index) for ev in runs]
    tracks = tracks_from(runs)
    frames = frame_samples(max(tr.end_sample for tr in tracks), args.fps)
    hybrid = next((i for i, tr in enumerate(tracks) if tr.q is not None), None)
    extent = view_extent(np.concatenate([tr.position for tr in tracks]), margin=1.0)
    masks = None if hybrid is None else focused_set_masks(make_controller(agents[hybrid]).sets, layout,
                                                          layout.schedule(), frames, tracks[hybrid].lam, extent, 160)
    title = f"{layout.name}: {attack_text(attacks[0])}"
    drawer = FrameDrawer(layout, layout.schedule(), tracks, extent=min(extent, 10.0), title=title)
    path = write_animation(drawer, frames, args.out, args.fps, masks, progress=not args.no_progress)
    print(f"wrote {path} ({len(frames)} frames, {time.perf_counter() - t0:.1f} s)")


def cmd_ctf(args) -> None:
    from .ctf import DEFAULT_NOISE, run_tournament

    result = run_tournament(args.out, games=args.games, seconds=args.seconds, noise=_noise(args, DEFAULT_NOISE),
                            seed=args.seed, swap_bases=args.swap_bases, red=args.red, blue=args.blue,
                            noise_phase=args.noise_phase, progress=not args.no_progress)
    print(Path(result["table"]).read_text())
    print(f"{result['episodes']} games in {result['seconds']:.1f} s; wrote {result['figure']}, {result['gif']}, "
          f"{result['table']}, {result['json']}")


def cmd_experiment(args) -> None:
    """`experiment NAME`: each experiment's parser holds its own options only (`add_experiment_options`)."""
    from . import experiments

    run = experiments.EXPERIMENTS[args.name]
    extra = {}
    if args.name == "fig8" and args.runs is not None:
        extra["runs"] = args.runs
    if args.name == "robustness":
        from .robustness import check_attack

        for kind in args.attack or ():
            check_attack(kind)
        options = {"attacks": args.attack, "eps_p": args.eps_p, "eps_xi": args.eps_xi, "layouts": args.layout,
                   "ics": args.ics, "facing": args.facing}
        extra.update({k: v if k == "ics" else tuple(v) for k, v in options.items() if v}, quick=args.quick)
    elif args.name in ("fig3", "fig6", "fig9") and args.attack:
        from .agents import parse_attack
        from .layouts import load as load_layout

        for spec in args.attack:
            parse_attack(spec, load_layout("paper-4"))  # a bad spec fails here, before any simulation
        extra["attacks"] = tuple(args.attack)
    if args.name == "random_layouts":
        extra.update({k: v for k, v in (("n_layouts", args.n_layouts), ("first_seed", args.first_seed),
                                        ("ics", args.ics)) if v is not None})
        if args.horizon is not None:
            from .config import EVAL

            extra["env"] = EVAL.replace(horizon=samples_of(args.horizon))
    result = run(args.out, agents=tuple(args.agent or run.default_agents), seed=args.seed,
                 progress=not args.no_progress, **extra)
    print(Path(result["table"]).read_text())
    wrote = [result[k] for k in ("figure", "table", "csv", "json") if result.get(k)]
    print(f"{result['episodes']} episodes in {result['seconds']:.1f} s; wrote {', '.join(wrote)}")


def cmd_select(args) -> None:
    from .experiments import select_hybrid
    from .report import markdown_table, write_json

    if args.attack and args.noise:
        raise MultiHyRLError("give --noise (the square wave) or --attack, not both")
    noise = _noise(args)
    rows = select_hybrid(args.pi0, args.pi1, args.layout, noise, ics=args.ics, seed=args.seed, sets=args.sets,
                         progress=not args.no_progress, attacks=tuple(args.attack or ()))
    print(markdown_table(rows, [k for k in rows[0] if not k.endswith("_sha256")]))  # the hashes go to --json only
    print(f"best: pi0={rows[0]['pi0']} pi1={rows[0]['pi1']} ({rows[0]['failures']} failures)")
    if args.json:
        doc = {"command": _command_line(), "layouts": args.layout, "ics": args.ics, "seed": args.seed,
               **({"attacks": args.attack} if args.attack else {"noise": [list(n) for n in noise]}),
               "sets": args.sets or "shipped", "rows": rows}
        print(f"wrote {write_json(doc, args.json)}")


# ------------------------------------------------------------------------------------ bench
def cmd_bench_env(args) -> None:
    from .bench import EnvBenchConfig, bench_env

    cfg = EnvBenchConfig(layout=args.layout, batch_size=args.batch_size, steps=args.steps, repeats=args.repeats,
                         seed=args.seed)
    print_json(bench_env(cfg), args.json)


def cmd_bench_train(args) -> None:
    from .bench import bench_train, bench_train_seeds

    options = dict(updates=args.updates, seed=args.seed, config=args.config, task=args.task, clutter=args.clutter,
                   overrides=tuple(args.set or ()))
    try:
        result = bench_train(**options) if args.n_seeds is None else bench_train_seeds(args.n_seeds, **options)
    except ValueError as exc:
        raise MultiHyRLError(f"bench train: {exc}") from None
    print_json(result, args.json)


def cmd_bench_sb3(args) -> None:
    _need_sb3("bench sb3")
    from .bench import bench_sb3

    print_json(bench_sb3(updates=args.updates, seed=args.seed, overrides=tuple(args.set or ())), args.json)


def _need_sb3(command: str) -> None:
    """Refuse a command of the optional `sb3` extra, in one line, when SB3 or PyTorch is missing."""
    import importlib.util

    missing = [name for name in ("stable_baselines3", "torch") if importlib.util.find_spec(name) is None]
    if missing:
        raise MultiHyRLError(f"{command} needs the optional 'sb3' extra ({', '.join(missing)} not installed): "
                             "pip install -e \".[sb3]\"")


def cmd_import_sb3(args) -> None:
    _need_sb3("import sb3")
    from .files import check_writable
    from .sb3 import import_model

    check_writable(Path(args.out) / "agent.npz", "--out")
    path = import_model(args.model, args.out, name=args.name)
    print(f"wrote {path} (use it as --agent {path}, or as pi0= / pi1= of a hybrid agent)")


def cmd_bench_adversary(args) -> None:
    from .bench import bench_adversary

    print_json(bench_adversary(victim=args.victim, updates=args.updates, seed=args.seed, kind=args.kind), args.json)


def cmd_sets_certify(args) -> None:
    from .hybrid.sets import certified_budgets, load

    layout = _load_layout(args.layout)
    result = certified_budgets(load(args.sets).with_band(args.band), layout, _setpoint(args, layout))
    print_json({**result, "band": args.band}, args.json)


def cmd_bench_sets(args) -> None:
    from .bench import bench_sets

    print_json(bench_sets(layout=args.layout, batch=args.batch), args.json)


# ------------------------------------------------------------------------ sets (Sec. 4.2-4.3)
def cmd_critical_points(args) -> None:
    from .artifacts import load_policy
    from .hybrid.critical import CriticalConfig, find_critical_points, save_critical_points
    from .plots import plot_critical_points

    cfg = CriticalConfig()
    cfg = cfg.replace(n_it=args.iterations or cfg.n_it, grid=args.grid or cfg.grid)
    result = find_critical_points(load_policy(args.agent), cfg, seed=args.seed, progress=not args.no_progress)
    result["agent"] = str(args.agent)
    path = save_critical_points(result, args.out, agent=args.agent)
    plot = plot_critical_points(result, Path(path).with_suffix(".png"))
    cp = result["critical_points"]
    print(f"{len(cp)} critical points, x in [{cp[:, 0].min():.2f}, {cp[:, 0].max():.2f}], "
          f"y in [{cp[:, 1].min():.2f}, {cp[:, 1].max():.2f}] ({result['seconds']:.1f} s); wrote {path}, {plot}")


def cmd_partition(args) -> None:
    from .hybrid import partition
    from .hybrid.critical import load_critical_points
    from .hybrid.sets import from_arrays

    critical = load_critical_points(args.critical)
    cfg = partition.PartitionConfig(keep_rough_overlap=not args.pure_svm,
                                    s3_outside_obstacle=args.s3_outside_obstacle)
    built = partition.build(critical["critical_points"], cfg, progress=not args.no_progress)
    sets = from_arrays(built["labels"], critical["critical_points"], cfg)
    path = sets.save(args.out, svm=built["svm"], stats=built["stats"],
                     critical_points_file=str(args.critical or "shipped"), source_agent=critical.get("agent"),
                     source_agent_sha256=critical.get("agent_sha256"), command=_command_line(),
                     wall_s=round(built["stats"]["seconds"], 1))
    print(json.dumps(built["stats"], indent=1))
    print(f"wrote {path}")


def cmd_sets_show(args) -> None:
    from .hybrid.sets import load
    from .plots import plot_sets

    layout = _load_layout(args.layout)
    print(f"wrote {plot_sets(load(args.sets), layout, _setpoint(args, layout), args.out)}")


def cmd_results(args) -> int:
    from .results_page import check_pages, rerun_pages, write_pages

    if args.rerun:
        failed = rerun_pages(args.pages or None, args.root, log=lambda msg: print(msg, file=sys.stderr))
        for line in failed:
            print(line, file=sys.stderr)
        print(f"{len(failed)} documented command(s) no longer give their files" if failed
              else "every marked command gives its committed file")
        return 1 if failed else 0
    differences = (check_pages if args.check else write_pages)(args.pages or None, args.root)
    for d in differences:
        print(d, file=sys.stderr if args.check else sys.stdout)
    if args.check:
        print(f"{len(differences)} table(s) differ from their raw files" if differences
              else "every generated table agrees with its raw file")
        return 1 if differences else 0
    print(f"rewrote {len(differences)} table(s)" if differences else "every generated table was up to date")
    return 0


def cmd_reproduce(args) -> None:
    from .reproduce import load_config, reproduce

    cfg = load_config(args.config, quick=args.quick, seed=args.seed)
    if args.seeds is not None:
        cfg = dataclasses.replace(cfg, seeds=args.seeds)
    if args.show_config:
        print(json.dumps(cfg.to_json(), indent=1))
        return
    log = (lambda msg: print(msg, file=sys.stderr, flush=True))
    if cfg.seeds:
        from .study import format_status, run_study, study_status

        if args.status:
            print(format_status(args.out, cfg, study_status(args.out, cfg)))
            return
        if args.ship:
            from .study import ship_seeds

            for path in ship_seeds(args.out, cfg, args.ship):
                print(f"shipped {path}")
            return
        run_study(args.out, cfg, progress=not args.no_progress, log=log)
        print(format_status(args.out, cfg, study_status(args.out, cfg)))
        return
    if args.status or args.ship:
        raise MultiHyRLError("--status and --ship read a seed study: give its --seeds (or a --config with `seeds`)")
    result = reproduce(args.out, cfg, start_from=args.start_from, until=args.until, progress=not args.no_progress,
                       log=log)
    ran = [name for name, r in result["stages"].items() if r["ran"]]
    print(f"{len(ran)} stage(s) ran ({', '.join(ran) or 'none: all cached'}) in {result['seconds']:.1f} s; "
          f"wrote {result['report']} and {result['provenance']}")
    if args.export:
        from .reproduce_report import export_report

        copied = export_report(args.out, args.export)
        print(f"exported the report and {len(copied) - 1} file(s) it needs to {args.export}")


# --------------------------------------------------------------------------------- parser
EXPERIMENT_HELP = {
    "fig3": "Fig. 3: the normal agent on paper-4 without noise and with eps_p = 0.2",
    "fig6": "Fig. 6: paper-8 and paper-10 under the four noise settings of Sec. 5",
    "fig8": "App. C.1 / Fig. 8: moving obstacles with a switching set point",
    "fig9": "App. C.2 / Fig. 9: radii 0.4-0.9 with the sets of the canonical radius",
    "random_layouts": "fresh random (O1)-(O3) layouts under the four noise settings",
    "robustness": "beyond the paper: agents x adaptive attacks x budgets x layouts",
    "ctf": "App. C.3 / Fig. 10: capture the flag, --red against --blue",
}
"""One line of `experiment --help` per experiment."""


def add_experiment_options(p: argparse.ArgumentParser, name: str) -> None:
    """The options of `experiment NAME` beyond --agent, --seed, --out and --no-progress: each experiment's own."""
    if name in ("fig3", "fig6", "fig9"):
        p.add_argument("--attack", action="append", metavar="KIND[:EPS_P,EPS_XI]",
                       help="attacks replacing the square-wave settings (repeatable; see evaluate)")
    if name == "fig8":
        p.add_argument("--runs", type=POSITIVE_INT, help="random starts per agent and noise setting (default 200)")
    if name == "robustness":
        p.add_argument("--attack", action="append", metavar="KIND",
                       help="attack kinds to run, KIND alone (budgets: --eps-p / --eps-xi; default: all)")
        p.add_argument("--eps-p", action="append", type=NONNEGATIVE, help="eps_p budgets at eps_xi = 0")
        p.add_argument("--eps-xi", action="append", type=NONNEGATIVE, help="eps_xi budgets at eps_p = 0")
        p.add_argument("--layout", action="append", metavar="NAME|FILE",
                       help="layouts ('holdout': the shipped random ones)")
        p.add_argument("--quick", action="store_true", help="one layout, three budgets, 20 starts")
        p.add_argument("--ics", help="starts (default paper: the paper's 100)")
        p.add_argument("--facing", action="append", choices=("towards", "away"),
                       help="the starts as given (towards p*) and / or turned by pi (away, over 20 s); repeatable; "
                            "default both (--quick: towards)")
    if name == "random_layouts":
        p.add_argument("--ics", help="starts on every layout (default circle:7:40)")
        p.add_argument("--n-layouts", type=POSITIVE_INT, help="how many layouts (default 33)")
        p.add_argument("--first-seed", type=int, help="the first layout seed (default 7001)")
        p.add_argument("--horizon", type=POSITIVE, metavar="SECONDS",
                       help="episode length in seconds (default 10, the paper's; 20 gives starts facing away time "
                            "to turn round)")


def _options() -> dict[str, argparse.ArgumentParser]:
    """Options shared by several commands, each declared once (argparse parent parsers)."""

    def parent(*spec):
        p = argparse.ArgumentParser(add_help=False)
        p.add_argument(*spec[0], **spec[1])
        return p

    return {
        "seed": parent(("--seed",), dict(type=int, default=0, help="PRNG seed (default 0)")),
        "json": parent(("--json",), dict(metavar="PATH", help="also write the JSON printed to stdout here")),
        "progress": parent(("--no-progress",), dict(action="store_true", help="no progress bar")),
        "layout": parent(("--layout",), dict(required=True, metavar="NAME|FILE", help="a layout name or file")),
        "setpoint": parent(("--setpoint",), dict(metavar="X,Y", help="set point p* (default: the layout's)")),
        "noise": parent(("--noise",), dict(action="append", metavar="EPS_P,EPS_XI",
                                           help="square-wave noise of eq. 15 (repeatable; default: the paper's "
                                                "four settings)")),
        "ics": parent(("--ics",), dict(default="paper", help="paper | circle:R:N[:PHASE[:TURN]] | "
                                                             "grid:XMIN:XMAX:YMIN:YMAX:N | FILE (default paper)")),
    }


def _training_arguments(p, default_out: str | None, config_cls=None, *, model: str = "agent",
                        steps_help: str = "total env steps (default: the config's, 5,000,000 for paper)") -> None:
    """The options every `multihyrl train ...` command shares; `--set` lists `config_cls`'s fields
    (default PPOConfig, which also gets `--config`)."""
    from .learning.ppo import PPOConfig

    ppo = config_cls is None
    config_cls = config_cls or PPOConfig
    p.add_argument("--steps", type=POSITIVE_INT, help=steps_help)
    p.add_argument("--out", default=default_out, required=default_out is None, metavar="DIR",
                   help="run folder (agent, checkpoints, curves)" + (f"; default {default_out}" if default_out else ""))
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    if ppo:
        p.add_argument("--config", default="paper", help="preset name or a JSON file of PPOConfig fields")
    fields = ", ".join(f"{name} ({f.metadata['help']}; default {f.default})"
                       for name, f in config_cls.overridable().items())
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help=f"override one {'PPO field' if ppo else 'setting'} (repeatable). Fields: {fields}")
    p.add_argument("--checkpoint-every", type=POSITIVE_INT, default=10, metavar="UPDATES",
                   help="save a resumable checkpoint every UPDATES updates (default 10)")
    p.add_argument("--snapshot-every", type=NONNEGATIVE_INT, default=0, metavar="UPDATES",
                   help=f"also keep the {model} every UPDATES updates under DIR/snapshots/ (0: never)")


def _seed_counts(text: str) -> tuple[int, ...]:
    """`--n-seeds 1,2,4,8` as an argparse `type=`: positive integers."""
    from .parsing import number

    try:
        return tuple(number(part.strip(), "--n-seeds", integer=True, minimum=1) for part in text.split(","))
    except MultiHyRLError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _seed_arguments(p) -> None:
    """`train normal|hybrid`'s K seeds in one vmapped program (`learning.multi_seed`)."""
    p.add_argument("--seeds", type=seed_list_arg, metavar="SEEDS",
                   help="with --vmap: the seeds trained together, e.g. 0-4, 1,3 or 1-4,0 (replaces --seed)")
    p.add_argument("--vmap", action="store_true",
                   help="train --seeds (default: --seed) in one jitted program, jax.vmap over the seeds, for "
                        "accelerators; seed S's agent and curve go to DIR/seed-S/, one checkpoint holds them all. "
                        "On a CPU separate processes are faster (docs/METHOD.md §5)")


def name_each_command(parser: argparse.ArgumentParser) -> None:
    """Give every command's own parser as the `command_parser` default of its arguments, so that an option it does
    not take is refused with that command's usage (`experiment ctf --agent X`), not the top-level one."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub.set_defaults(command_parser=sub)
                name_each_command(sub)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .experiments import EXPERIMENTS

    o = _options()
    parser = argparse.ArgumentParser(prog="multihyrl", description="MultiHyRL reference implementation (JAX).")
    parser.add_argument("--version", action="version", version=f"multihyrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    layout = sub.add_parser("layout", help="list, show, validate or generate obstacle layouts")
    lsub = layout.add_subparsers(dest="layout_command", required=True, metavar="ACTION")
    p = lsub.add_parser("list", help="the paper's layouts by name")
    p.set_defaults(func=cmd_layout_list)
    p = lsub.add_parser("show", help="draw a layout, p* and the image footprint at a sample pose",
                        parents=[o["setpoint"]])
    p.add_argument("layout", metavar="NAME|FILE")
    p.add_argument("--out", required=True, metavar="PNG")
    p.add_argument("--pose", metavar="X,Y,THETA", help="sample pose (default: in front of obstacle 1)")
    p.set_defaults(func=cmd_layout_show)
    p = lsub.add_parser("validate", help="check the obstacle properties (O1)-(O3); exit 2 if violated",
                        parents=[o["setpoint"]])
    p.add_argument("layout", metavar="NAME|FILE")
    p.set_defaults(func=cmd_layout_validate)
    p = lsub.add_parser("random", help="a seeded random layout satisfying (O1)-(O3), as JSON", parents=[o["seed"]])
    p.add_argument("--obstacles", type=POSITIVE_INT, required=True)
    p.add_argument("--radius", type=POSITIVE, default=0.5, help="obstacle radius (default 0.5)")
    p.add_argument("--extent", type=POSITIVE, default=7.0, help="centres in [-extent, extent]^2 (default 7)")
    p.add_argument("--within", type=POSITIVE, default=None, metavar="R", help="centres also within R of p*")
    p.add_argument("--out", metavar="JSON")
    p.set_defaults(func=cmd_layout_random)

    train = sub.add_parser("train", help="train agents with PPO (background-friendly, resumable)")
    tsub = train.add_subparsers(dest="train_command", required=True, metavar="AGENT")
    p = tsub.add_parser("normal", help="the normal agent of Sec. 3.2 in the canonical setting",
                        parents=[o["seed"], o["progress"]])
    _training_arguments(p, default_out="runs/normal")
    _seed_arguments(p)
    p.set_defaults(func=cmd_train_normal)
    p = tsub.add_parser("hybrid", help="pi_0 / pi_1 of Sec. 4.4, restricted to M^ext_q",
                        parents=[o["seed"], o["progress"]])
    p.add_argument("--mode", type=int, choices=[0, 1], required=True, help="q: 0 = M^ext_0 (clockwise), 1 = M^ext_1")
    p.add_argument("--init", default="normal",
                   help="agent to start from (footnote 8; default: the shipped normal agent), or 'none' for a "
                        "fresh orthogonal init from --seed (how the shipped pi_0 / pi_1 were trained)")
    p.add_argument("--sets", default=None, metavar="FILE", help="default: the shipped sets")
    p.add_argument("--critical-start-fraction", type=FRACTION, default=0.0, metavar="F",
                   help="fraction of starts drawn near the critical points (default 0: uniform on M^ext_q, "
                        "docs/METHOD.md §12)")
    p.add_argument("--far-start-fraction", type=FRACTION, default=0.0, metavar="G",
                   help="fraction of starts drawn on M^ext_q farther from p* than the paper's 6 m, up to the "
                        "start box's corners (default 0: the paper's starts; docs/METHOD.md §12.4)")
    p.add_argument("--far-start-heading", choices=["towards", "away"], default="towards",
                   help="headings of the far starts: towards p* plus U(-pi/2, pi/2) (default), or turned by pi so "
                        "that p* lies behind (docs/METHOD.md §12.4)")
    p.add_argument("--pursuit-fraction", type=FRACTION, default=0.0, metavar="F",
                   help="fraction of episodes whose p* moves at a constant velocity away from the obstacle, as a "
                        "flag carrier a chaser follows (default 0: the paper's fixed p*; docs/METHOD.md §12.5)")
    p.add_argument("--pursuit-speed", type=NONNEGATIVE, default=0.8, metavar="V",
                   help="largest speed of a moving p*, m/s (uniform in [0, V]; default 0.8)")
    p.add_argument("--world-barrier", action="store_true",
                   help="the world's edge joins the barrier's boundaries, so that leaving the world costs what "
                        "leaving M^ext_q costs (default off: the paper's reward; docs/METHOD.md §12.6)")
    p.add_argument("--obstacle-margin", type=NONNEGATIVE, default=0.0, metavar="M",
                   help="the barrier sees obstacles M metres larger than they are, so that grazing one costs what "
                        "touching it costs; collisions keep the true radii (default 0: the paper's reward; "
                        "docs/METHOD.md §12.7)")
    p.add_argument("--sway-fraction", type=FRACTION, default=0.0, metavar="F",
                   help="fraction of episodes whose focused obstacle oscillates across the line to p*, as App. C.1's "
                        "obstacles do (default 0: the paper's static obstacle; docs/METHOD.md §12.8)")
    p.add_argument("--sway-amplitude", type=NONNEGATIVE, default=1.0, metavar="A",
                   help="largest amplitude of the oscillation, m (uniform in [0, A]; period 12 s; default 1)")
    p.add_argument("--set-barrier", choices=["inside", "outside"], default="inside",
                   help="inside: Sec. 4.4's barrier on the boundary of M^ext_q from inside (default); outside: the "
                        "authors' released reward, no set barrier inside, a clipped one and 1 per second outside "
                        "(docs/METHOD.md §12.1)")
    p.add_argument("--clutter", type=NONNEGATIVE_INT, default=0, metavar="N",
                   help="up to N partner obstacles per episode around the focused one (default 0: the paper's "
                        "one-obstacle task; docs/METHOD.md §12.3)")
    _training_arguments(p, default_out=None)
    _seed_arguments(p)
    p.set_defaults(func=cmd_train_hybrid)
    p = tsub.add_parser("adversary", help="a learned attacker (SA-RL or PA-AD) against a frozen victim, "
                        "docs/METHOD.md §16", parents=[o["seed"], o["progress"]])
    p.add_argument("--victim", default="normal", metavar="AGENT",
                   help="the agent attacked: normal, normal-noise, hybrid, authors-hybrid or any --agent spec")
    p.add_argument("--kind", choices=ADVERSARY_KINDS, default="sa-rl",
                   help="sa-rl: the policy outputs the perturbation; pa-ad: a direction in the victim's action "
                        "space, realised by the box candidate that moves the victim's action farthest along it "
                        "(default sa-rl)")
    p.add_argument("--eps-p", type=NONNEGATIVE, default=0.2, help="position budget (default 0.2)")
    p.add_argument("--eps-xi", type=NONNEGATIVE, default=0.0, help="heading budget (default 0)")
    from .adversary import AdversaryConfig

    _training_arguments(p, None, AdversaryConfig, model="adversary", steps_help="total samples (default 1,000,000)")
    p.set_defaults(func=cmd_train_adversary)

    from .reproduce import STAGE_NAMES

    p = sub.add_parser("reproduce", help="MultiHyRL from nothing: every stage cached and resumable, then a report",
                       parents=[o["progress"]])
    p.add_argument("--out", default="runs/reproduce", metavar="DIR", help="default runs/reproduce")
    p.add_argument("--seed", type=NONNEGATIVE_INT, default=None,
                   help="base seed (default: the config's, 0): normal agent, Algorithm 1 and pi_0; pi_1 uses seed + 1")
    p.add_argument("--config", metavar="FILE", help="TOML or JSON of ReproduceConfig fields (see --show-config)")
    p.add_argument("--quick", action="store_true", help="tiny budgets end to end (a smoke test, minutes)")
    p.add_argument("--from", dest="start_from", choices=STAGE_NAMES, metavar="STAGE",
                   help=f"rerun this stage and the stages that read its outputs ({', '.join(STAGE_NAMES)})")
    p.add_argument("--until", choices=STAGE_NAMES, metavar="STAGE", help="stop after this stage")
    p.add_argument("--show-config", action="store_true", help="print the resolved configuration as JSON and stop")
    p.add_argument("--seeds", type=seed_list_arg, metavar="SEEDS",
                   help="a seed study: the pi stages at each training seed (e.g. 0-4 or 1-4,0; in this order), "
                   "the shipped normal agent, critical points and sets held fixed (docs/CLI.md)")
    p.add_argument("--status", action="store_true", help="a seed study's trainings: done, running, left; time left")
    p.add_argument("--ship", metavar="FAMILY", help="copy a seed study's finished pairs into the package as "
                   "FAMILY@K (artifacts/seeds/FAMILY/seed-K/; seed 0 of `hybrid` is checked against the shipped pair)")
    p.add_argument("--export", metavar="DEST", help="then copy the report, what it links to, the config, the "
                   "provenance and the run's agents and sets to DEST (how docs/reproduce/ is made)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("results", help="write the results pages' generated tables from the committed raw results "
                       "(`--check`: exit 1 naming the first difference)",
                       description="Every table between '<!-- results: SOURCE KIND [fields=A,B] -->' and "
                       "'<!-- /results -->' on the pages is rewritten from its JSON file (docs/CLI.md).")
    p.add_argument("pages", nargs="*", help="Markdown pages, from --root (default: README.md docs/RESULTS.md)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 when a table differs from its file")
    p.add_argument("--root", default=".", help="the repository's root, which the pages and sources are relative to")
    p.add_argument("--rerun", action="store_true", help="run each command marked '<!-- rerun: multihyrl ... --json "
                   "PATH -->' again and compare its output with PATH; exit 1 when one differs")
    p.set_defaults(func=cmd_results)

    check = sub.add_parser("check", help="sanity checks of trained agents")
    csub = check.add_subparsers(dest="check_command", required=True, metavar="AGENT")
    p = csub.add_parser("normal", help="canonical setting, no noise: fraction reaching p*, touching the obstacle",
                        parents=[o["seed"], o["json"]])
    p.add_argument("--agent", default="normal", help="shipped agent name or path (default: the shipped normal agent)")
    p.add_argument("--episodes", type=POSITIVE_INT, default=300, help="episodes (default 300)")
    p.set_defaults(func=cmd_check_normal)

    p = sub.add_parser("evaluate", help="sample-and-hold closed-loop evaluation under measurement noise (App. B.4)",
                       parents=[o["layout"], o["noise"], o["ics"], o["setpoint"], o["seed"], o["progress"]])
    p.add_argument("--agent", default="normal", help="shipped agent name, agent file or hybrid spec (docs/CLI.md)")
    p.add_argument("--substeps", type=POSITIVE_INT, default=10,
                   help="event-detection chords per 50 ms hold (default 10)")
    p.add_argument("--attack", action="append", metavar="KIND[:EPS_P,EPS_XI]",
                   help="an attack instead of --noise (repeatable): square, uniform, bias, action, lookahead, "
                        "switch, mpc, learned:NAME_OR_DIR, replay:FILE (a falsify counterexample, with its starts; "
                        "docs/CLI.md); default budget 0.2,0")
    p.add_argument("--json", metavar="PATH", help="full per-episode results (instead of the summary on stdout)")
    p.add_argument("--plot", metavar="PNG", help="trajectory panels, one per noise setting")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("falsify", help="search each start for a perturbation sequence within the budget that makes "
                       "the agent fail; replayable counterexamples", parents=[o["layout"], o["ics"], o["seed"],
                                                                            o["json"], o["progress"]])
    p.add_argument("--agent", default="normal", help="shipped agent name, agent file or hybrid spec (default normal)")
    p.add_argument("--eps-p", type=NONNEGATIVE, default=0.2, metavar="EPS_P", help="position budget (default 0.2)")
    p.add_argument("--eps-xi", type=NONNEGATIVE, default=0.0, metavar="EPS_XI", help="heading budget (default 0)")
    p.add_argument("--budget", type=POSITIVE_INT, default=195, metavar="ROLLOUTS",
                   help="rollouts per start at most: the 3 adaptive attacks and their restarts, then rounds of "
                        "--population (default 195)")
    p.add_argument("--population", type=GRID_SIDE, default=32, help="candidates per start and round (default 32)")
    p.add_argument("--adaptive", default="action,lookahead,switch", metavar="KIND,...",
                   help="the shipped closed-loop attacks run first (default action,lookahead,switch; mpc may be added, "
                        "at about 100 times their cost)")
    p.add_argument("--restarts", type=NONNEGATIVE_INT, default=2,
                   help="reruns of each adaptive attack with other random candidates (default 2)")
    p.add_argument("--segments", type=POSITIVE_INT, default=20,
                   help="pieces of a candidate sequence (default 20: 0.5 s each over 10 s)")
    p.add_argument("--min-budget", metavar="EPS,EPS,...",
                   help="the minimal breaking budget per start instead: falsify at each eps_p of this increasing "
                        "grid in turn, on the starts no smaller one broke (e.g. 0.05,0.1,0.2,0.3)")
    p.add_argument("--out", metavar="DIR", help="write DIR/counterexamples.npz (for --attack replay:FILE) and "
                                                "DIR/falsify.json (with --min-budget: DIR/eps-E/ per budget and "
                                                "DIR/minimal_budget.json)")
    p.set_defaults(func=cmd_falsify)

    p = sub.add_parser("arc", help="one hybrid episode: trajectory by active policy, q and lambda against time",
                       parents=[o["layout"], o["seed"]])
    p.add_argument("--agent", default="hybrid", help="a hybrid agent or spec (default hybrid)")
    p.add_argument("--start", required=True, metavar="X,Y[,THETA]", help="default heading: towards p*")
    p.add_argument("--noise", default="0.2,0", metavar="EPS_P,EPS_XI", help="square-wave noise (default 0.2,0)")
    p.add_argument("--out", required=True, metavar="PNG")
    p.set_defaults(func=cmd_arc)

    p = sub.add_parser("animate", help="animate one start of one or several agents under the same noise (GIF/MP4)",
                       parents=[o["layout"], o["seed"], o["progress"]])
    p.add_argument("--agent", action="append", help="agent(s) to draw (repeatable; default: normal and hybrid)")
    p.add_argument("--start", metavar="X,Y[,THETA]",
                   help="default heading: towards p* (required unless --attack replay:FILE:INDEX gives it)")
    p.add_argument("--noise", metavar="EPS_P,EPS_XI", help="square-wave noise (default 0,0)")
    p.add_argument("--attack", metavar="KIND[:EPS_P,EPS_XI]", help="an attack instead of --noise (see evaluate)")
    p.add_argument("--seconds", type=POSITIVE, default=10.0, help="run length (default 10)")
    p.add_argument("--fps", type=POSITIVE, default=20.0, help="frames per second of run time (default 20: one per "
                                                              "sample)")
    p.add_argument("--out", required=True, metavar="FILE.gif|FILE.mp4")
    p.set_defaults(func=cmd_animate)

    experiment = sub.add_parser("experiment", help="reproduce a paper figure with tables (`experiment NAME --help`: "
                                "that experiment's options)")
    esub = experiment.add_subparsers(dest="name", required=True, metavar="NAME")
    for name in sorted(EXPERIMENTS):
        p = esub.add_parser(name, help=EXPERIMENT_HELP[name], parents=[o["seed"], o["progress"]])
        p.add_argument("--agent", action="append",
                       help="agent(s) to run (repeatable; default: " + (" and ".join(EXPERIMENTS[name].default_agents)
                                                                       or "RobustnessConfig.agents, docs/CLI.md") + ")")
        add_experiment_options(p, name)
        p.add_argument("--out", default="out", metavar="DIR", help="default out")
        p.set_defaults(func=cmd_experiment)
    p = esub.add_parser("ctf", help=EXPERIMENT_HELP["ctf"], parents=[o["seed"], o["progress"]])
    p.add_argument("--games", type=POSITIVE_INT, default=200, help="games per noise setting (default 200)")
    p.add_argument("--seconds", type=POSITIVE, default=250.0, help="seconds per game (default 250 = 5,000 samples)")
    p.add_argument("--noise", action="append", metavar="EPS_P,EPS_XI",
                   help="square-wave noise of eq. 15 (repeatable; default 0.2,0 then the paper's other three)")
    p.add_argument("--swap-bases", action="store_true", help="play half of the games with the bases exchanged")
    p.add_argument("--red", default="normal", metavar="AGENT", help="the red player (default normal)")
    p.add_argument("--blue", default="hybrid", metavar="AGENT", help="the blue player (default hybrid)")
    p.add_argument("--noise-phase", choices=["fixed", "random"], default="fixed",
                   help="square-wave phase, the same in every game or a coin flip per game (default fixed)")
    p.add_argument("--out", default="out", metavar="DIR", help="default out")
    p.set_defaults(func=cmd_ctf)

    p = sub.add_parser("select", help="choose (pi_0, pi_1) among candidates on validation layouts",
                       parents=[o["noise"], o["seed"], o["progress"]])
    p.add_argument("--json", metavar="PATH", help="also write every candidate's scores and the choice as JSON here "
                                                  "(stdout gets the Markdown table)")
    p.add_argument("--pi0", nargs="+", required=True, metavar="AGENT", help="pi_0 candidates (names or files)")
    p.add_argument("--pi1", nargs="+", required=True, metavar="AGENT", help="pi_1 candidates")
    p.add_argument("--layout", nargs="+", required=True, metavar="NAME|FILE",
                   help="validation layouts (keep the reported figure's layouts out); 'validation' and "
                        "'holdout' name the shipped random layouts")
    p.add_argument("--ics", default="circle:7:100", help="paper | circle:R:N[:PHASE[:TURN]] | grid:... | FILE")
    p.add_argument("--sets", metavar="FILE", help="default: the shipped sets ('authors': theirs)")
    p.add_argument("--attack", action="append", metavar="KIND[:EPS_P,EPS_XI]",
                   help="score under these attacks instead of --noise (repeatable; see evaluate)")
    p.set_defaults(func=cmd_select)

    p = sub.add_parser("critical-points", help="Algorithm 1: critical points of an agent (canonical setting)",
                       parents=[o["seed"], o["progress"]])
    p.add_argument("--agent", default="normal", help="the agent whose critical points (default normal)")
    p.add_argument("--out", default="out/critical_points.npz", metavar="FILE", help="default out/critical_points.npz")
    p.add_argument("--iterations", type=POSITIVE_INT, help="n_it (default 20, docs/METHOD.md §6)")
    p.add_argument("--grid", type=GRID_SIDE, metavar="N",
                   help="points per side of the first iteration's grid (default 20, docs/METHOD.md §6; 2 or more)")
    p.set_defaults(func=cmd_critical_points)
    p = sub.add_parser("partition", help="build the extended overlapping sets from critical points (Sec. 4.3)",
                       parents=[o["progress"]])
    p.add_argument("--critical", default=None, metavar="FILE", help="default: the shipped critical points")
    p.add_argument("--out", default="out/sets.npz", metavar="FILE", help="default out/sets.npz")
    p.add_argument("--pure-svm", action="store_true",
                   help="the paper's pure SVM labels (default: the rough overlap S1-S3 is kept after smoothing)")
    p.add_argument("--s3-outside-obstacle", action="store_true",
                   help="stop the S3 band at the obstacle, as Sec. 4.3's text says (default: through it, as "
                        "the authors' released SVM has it; docs/METHOD.md §7)")
    p.set_defaults(func=cmd_partition)
    sets_p = sub.add_parser("sets", help="inspect the extended overlapping sets")
    ssub = sets_p.add_subparsers(dest="sets_command", required=True, metavar="ACTION")
    p = ssub.add_parser("show", help="draw M_0,l (blue), M_1,l (green), overlap (red), Voronoi boundaries",
                        parents=[o["layout"], o["setpoint"]])
    p.add_argument("--sets", metavar="FILE", help="default: the shipped sets")
    p.add_argument("--out", required=True, metavar="PNG")
    p.set_defaults(func=cmd_sets_show)
    p = ssub.add_parser("certify", help="set geometry: budgets eps*_q, eps*_lambda below which q / lambda cannot "
                        "chatter at a fixed true position (not a closed-loop certificate)",
                        parents=[o["layout"], o["setpoint"], o["json"]])
    p.add_argument("--sets", metavar="FILE", help="default: the shipped sets")
    p.add_argument("--band", type=NONNEGATIVE, default=0.0, metavar="METRES",
                   help="focus rule with an overlap band (docs/METHOD.md §8.1; default 0: the paper's rule)")
    p.set_defaults(func=cmd_sets_certify)

    imp = sub.add_parser("import", help="bring an agent trained elsewhere in (Stable-Baselines3)")
    isub = imp.add_subparsers(dest="import_command", required=True, metavar="FROM")
    p = isub.add_parser("sb3", help="an SB3 PPO model of the paper's network (multihyrl.sb3) -> DIR/agent.npz; "
                                    "needs the sb3 extra")
    p.add_argument("model", metavar="MODEL.zip", help="a model saved by SB3's model.save")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for agent.npz and its sidecar agent.json")
    p.add_argument("--name", default=None, help="the agent's name in tables (default: the file's stem)")
    p.set_defaults(func=cmd_import_sb3)

    bench = sub.add_parser("bench", help="throughput benchmarks (JSON)")
    bsub = bench.add_subparsers(dest="bench_command", required=True, metavar="WHAT")
    p = bsub.add_parser("env", help="batched reset+step with images, env-steps/s", parents=[o["seed"], o["json"]])
    p.add_argument("--layout", default="paper-8", help="default paper-8")
    p.add_argument("--batch-size", type=POSITIVE_INT, default=1024, help="environments (default 1024)")
    p.add_argument("--steps", type=POSITIVE_INT, default=200, help="steps per env in one timed rollout (default 200)")
    p.add_argument("--repeats", type=POSITIVE_INT, default=3, help="timed rollouts, the best kept (default 3)")
    p.set_defaults(func=cmd_bench_env)
    p = bsub.add_parser("train", help="end-to-end PPO loop with the paper config, env-steps/s",
                        parents=[o["seed"], o["json"]])
    p.add_argument("--updates", type=POSITIVE_INT, default=2,
                   help="PPO updates timed after a warm-up update (default 2)")
    p.add_argument("--config", default="paper", choices=["paper"], help="default paper")
    p.add_argument("--task", default="normal", choices=["normal", "pi0", "pi1"],
                   help="the normal agent's task (default) or pi_q's restricted to its set (Sec. 4.4)")
    p.add_argument("--clutter", type=NONNEGATIVE_INT, default=0, metavar="N",
                   help="pi tasks: 0..N partner obstacles per episode, as `train hybrid --clutter` "
                        "(reproduce's pi stages: 3; default 0)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override one PPO field (repeatable), as in `train`")
    p.add_argument("--n-seeds", type=_seed_counts, metavar="K,K,...",
                   help="time K seeds vmapped in one update (`train --vmap`) for each K, e.g. 1,2,4,8: a row per K "
                        "with aggregate and per-seed env-steps/s, the best of --updates")
    p.set_defaults(func=cmd_bench_train)
    p = bsub.add_parser("sb3", help="Stable-Baselines3's PPO on the paper's network beside `bench train` "
                        "(env-steps/s; needs the sb3 extra)", parents=[o["seed"], o["json"]])
    p.add_argument("--updates", type=POSITIVE_INT, default=1, help="whole PPO updates timed for each (default 1)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override one PPO field for both (repeatable), e.g. n_steps=256 for a short run")
    p.set_defaults(func=cmd_bench_sb3)
    p = bsub.add_parser("adversary", help="the learned adversary's PPO against a victim, samples/s",
                        parents=[o["seed"], o["json"]])
    p.add_argument("--victim", default="normal", metavar="AGENT", help="default normal")
    p.add_argument("--kind", choices=ADVERSARY_KINDS, default="sa-rl", help="the adversary's kind (default sa-rl)")
    p.add_argument("--updates", type=POSITIVE_INT, default=3, help="updates timed after a warm-up update (default 3)")
    p.set_defaults(func=cmd_bench_adversary)
    p = bsub.add_parser("sets", help="set-membership queries per second (Sets.contains) on a layout",
                        parents=[o["json"]])
    p.add_argument("--layout", default="paper-10", help="default paper-10")
    p.add_argument("--batch", type=POSITIVE_INT, default=1_000_000, help="queries per timed call (default 1,000,000)")
    p.set_defaults(func=cmd_bench_sets)
    name_each_command(parser)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line on stderr, like errors (no source location)."""
    print(f"multihyrl: warning: {message}", file=sys.stderr if file is None else file)


_NEGATIVE = re.compile(r"^-\.?\d[\d.eE+\-,]*$")


def _valued_options(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string, in any subcommand, that takes a value."""
    found = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _valued_options(sub)
        elif action.option_strings and action.nargs != 0:
            found |= set(action.option_strings)
    return found


def join_negative_values(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """`--pose -3.5,0.3,0.2` as `--pose=-3.5,0.3,0.2`: argparse would read a value that starts
    with '-' and holds a comma as an unknown option."""
    valued, out = _valued_options(parser), []
    for token in argv:
        if out and out[-1] in valued and _NEGATIVE.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def check_outputs(args) -> None:
    """An output that cannot be written is found before the work: `--json` and `--plot` files, and
    `--out` (a file where it has a suffix, `x.png`, else a folder, which is not created here)."""
    from .files import check_folder_writable, check_writable

    for dest in ("json", "plot"):
        if isinstance(getattr(args, dest, None), str):
            check_writable(getattr(args, dest), f"--{dest}")
    out = getattr(args, "out", None)
    if isinstance(out, str):
        (check_writable if Path(out).suffix and not Path(out).is_dir() else check_folder_writable)(out, "--out")


AGENT_OPTIONS = ("agent", "victim", "red", "blue", "pi0", "pi1")
"""The options that name agents (a shipped name, a file or a hybrid spec, docs/CLI.md)."""


def check_agent_options(args) -> None:
    """Load every agent the command line names once, before any work: a bad name, file or spec is
    one line and exit 2 at the start, not after the agents before it have run."""
    from .agents import make_controller

    for dest in AGENT_OPTIONS:
        value = getattr(args, dest, None)
        for spec in [value] if isinstance(value, str) else value or ():
            make_controller(spec)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(join_negative_values(sys.argv[1:] if argv is None else list(argv), parser))
    if unknown:  # exit 2 with the usage of the command that was given them
        getattr(args, "command_parser", parser).error(f"unrecognized arguments: {' '.join(unknown)}")
    _enable_compilation_cache()
    warnings.showwarning = _show_warning
    try:
        check_outputs(args)
        check_agent_options(args)
        code = args.func(args)  # None, or an exit status of its own (`results --check`: 1 when a page differs)
    except TrainingInterrupted as exc:  # a requested stop, not an error: 128 + the signal, like a shell
        print(f"multihyrl: {exc}", file=sys.stderr)
        return exc.exit_code
    except MultiHyRLError as exc:
        print(f"multihyrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("multihyrl: interrupted", file=sys.stderr)
        return 130
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
