"""The `multihyrl` command. Every subcommand is documented in docs/CLI.md and by `--help`.

Bad input ends in one message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from .errors import MultiHyRLError


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise MultiHyRLError(f"{what} must be {n} comma-separated numbers, got '{text}'") from None
    if len(values) != n:
        raise MultiHyRLError(f"{what} must be {n} comma-separated numbers, got '{text}'")
    return values


CACHE_ENV = "MULTIHYRL_COMPILATION_CACHE"


def compilation_cache_dir(environ) -> str | None:
    """Where the CLI keeps JAX's persistent compilation cache, or None for no cache.

    `MULTIHYRL_COMPILATION_CACHE` names the folder (`off` disables it); a `JAX_COMPILATION_CACHE_DIR`
    the user set already wins (JAX reads it itself); the default is `$XDG_CACHE_HOME/multihyrl/jax`
    (`~/.cache/multihyrl/jax`). A cached program is the same XLA executable, so results do not change;
    a rerun skips the compilation (about 12 of the 30 s of `experiment fig6`, docs/RESULTS.md).
    """
    choice = environ.get(CACHE_ENV, "").strip()
    if choice.lower() in ("off", "0", "none", "false") or environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    if choice:
        return str(Path(choice).expanduser())
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "multihyrl" / "jax")


def _enable_compilation_cache() -> None:
    path = compilation_cache_dir(os.environ)
    if path is not None:
        import jax

        jax.config.update("jax_compilation_cache_dir", path)


def _command_line() -> str:
    """The command as typed, for artefact sidecars ('' when not run from the `multihyrl` script)."""
    return "multihyrl " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("multihyrl") else ""


def _fraction(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got '{text}'") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value}")
    return value


def write_json(data: dict, path: str | None) -> None:
    """Print `data` as JSON and, with a path, also write it there."""
    text = json.dumps(data, indent=2)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
    print(text)


def _load_layout(spec: str):
    from . import layouts

    layout = layouts.load(spec)
    for v in layouts.check(layout):
        warnings.warn(f"layout '{layout.name}' relaxes {v}", stacklevel=2)
    return layout


# ---------------------------------------------------------------------------------- layout
def cmd_layout_list(args) -> None:
    from . import layouts

    for name in layouts.names():
        layout = layouts.load(name)
        relaxed = f"  relaxes {', '.join(layout.relaxes)}" if layout.relaxes else ""
        print(f"{name:14s} {layout.n_obstacles:2d} obstacles  p* = {tuple(float(v) for v in layout.setpoint)}{relaxed}")


def cmd_layout_validate(args) -> None:
    from . import layouts

    layout = layouts.load(args.layout, strict=False)
    setpoint = _floats(args.setpoint, 2, "--setpoint") if args.setpoint else None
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

    from .plots import plot_layout

    layout = _load_layout(args.layout)
    setpoint = _floats(args.setpoint, 2, "--setpoint") if args.setpoint else tuple(float(v) for v in layout.setpoint)
    if args.pose:
        x, y, theta = _floats(args.pose, 3, "--pose")
        pose = (np.array([x, y]), theta)
    else:  # in front of obstacle 1, on the side of p*, looking at it
        c = np.asarray(layout.centres[0], np.float64)
        away = np.asarray(setpoint) - c
        away = away / (np.linalg.norm(away) or 1.0)
        p = c + (float(layout.radii[0]) + 0.6) * away
        pose = (p, float(np.arctan2(*(c - p)[::-1])) + 0.4)
    out = plot_layout(layout, setpoint, pose, args.out)
    print(f"wrote {out}")


def cmd_layout_random(args) -> None:
    from . import layouts

    layout = layouts.random_layout(args.seed, args.obstacles, radius=args.radius, extent=args.extent)
    data = layout.to_dict()
    if args.out:
        Path(args.out).write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {args.out}")
    else:
        print(json.dumps(data, indent=2))


# ----------------------------------------------------------------------------------- bench
def cmd_bench_env(args) -> None:
    from .bench import EnvBenchConfig, bench_env

    cfg = EnvBenchConfig(layout=args.layout, batch_size=args.batch_size, steps=args.steps, repeats=args.repeats,
                         seed=args.seed)
    write_json(bench_env(cfg), args.json)


# ----------------------------------------------------------------------------------- train
def _ppo_config(args):
    from .learning.ppo import PRESETS, PPOConfig

    if args.config in PRESETS:
        cfg = PRESETS[args.config]
    else:
        try:
            cfg = PPOConfig.from_dict(json.loads(Path(args.config).read_text()))
        except OSError as exc:
            raise MultiHyRLError(f"--config: not a preset ({sorted(PRESETS)}) and not readable: {exc.strerror}") from None
        except (ValueError, TypeError) as exc:
            raise MultiHyRLError(f"--config '{args.config}': not a valid PPO config ({exc})") from None
    changes = {}
    for item in args.set or []:
        key, _, value = item.partition("=")
        if not hasattr(cfg, key) or key in ("network", "env"):
            raise MultiHyRLError(f"--set {item}: unknown PPO field '{key}'")
        kind = type(getattr(cfg, key))
        try:
            changes[key] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
        except ValueError:
            raise MultiHyRLError(f"--set {item}: '{value}' is not a {kind.__name__}") from None
    if args.steps is not None:
        changes["total_steps"] = args.steps
    cfg = cfg.replace(**changes)
    if args.checkpoint_every <= 0 or args.snapshot_every < 0:
        raise MultiHyRLError("--checkpoint-every must be > 0 and --snapshot-every >= 0")
    if cfg.total_steps <= 0 or cfg.rollout_size % cfg.minibatch_size:
        raise MultiHyRLError("total_steps must be > 0 and n_envs * n_steps a multiple of minibatch_size")
    return cfg


def cmd_train_normal(args) -> None:
    from .learning.train import run_training

    cfg = _ppo_config(args)
    command = _command_line()
    path = run_training(cfg, args.seed, args.out, resume=args.resume, checkpoint_every=args.checkpoint_every,
                        snapshot_every=args.snapshot_every,
                        name="normal", command=command, progress=not args.no_progress)
    print(f"wrote {path} (curve: {Path(args.out) / 'curve.png'})")


def cmd_train_hybrid(args) -> None:
    from .artifacts import ROOT, agent_path
    from .hybrid.policies import set_task
    from .hybrid.sets import load
    from .learning.checkpoint import load_agent
    from .learning.train import run_training

    cfg = _ppo_config(args)
    # --init none: orthogonal init from --seed; the authors' released pi_q are uncorrelated
    # with their released normal agent (README "Conventions"), footnote 8 makes init optional
    init_params, init_info = (None, {}) if args.init == "none" else load_agent(agent_path(args.init))
    sets = load(args.sets)
    sets_file = Path(args.sets).with_suffix(".json") if args.sets else ROOT / "sets" / "sets.json"
    task = set_task(sets, args.mode, cfg.env, critical_start_fraction=args.critical_start_fraction)
    command = _command_line()
    path = run_training(cfg, args.seed, args.out, resume=args.resume, checkpoint_every=args.checkpoint_every,
                        snapshot_every=args.snapshot_every,
                        task=task, init_from=init_params, name=f"pi{args.mode}", command=command,
                        progress=not args.no_progress,
                        extra_meta={"init_from": str(args.init), "init_sha256": init_info.get("params_sha256"),
                                    "sets": str(args.sets or "shipped"),
                                    "sets_sha256": json.loads(sets_file.read_text())["sha256"], "mode": args.mode,
                                    "critical_start_fraction": args.critical_start_fraction})
    print(f"wrote {path} (curve: {Path(args.out) / 'curve.png'})")


def cmd_check_normal(args) -> None:
    from .artifacts import load_policy
    from .learning.check import canonical_check

    policy = load_policy(args.agent)
    result = canonical_check(policy, episodes=args.episodes, seed=args.seed)
    result["agent"] = str(args.agent)
    write_json(result, args.json)


# -------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args) -> None:
    import time

    from .experiments import make_controller
    from .sim import PAPER_NOISE, SimConfig, SquareWave, evaluate, outcome_table, parse_ics, plot_evaluations

    layout = _load_layout(args.layout)
    setpoint = _floats(args.setpoint, 2, "--setpoint") if args.setpoint else tuple(float(v) for v in layout.setpoint)
    noise = [_floats(n, 2, "--noise") for n in args.noise] if args.noise else list(PAPER_NOISE)
    if any(v < 0 for n in noise for v in n):
        raise MultiHyRLError("--noise magnitudes must be >= 0")
    starts = parse_ics(args.ics, setpoint)
    controller = make_controller(args.agent)
    cfg = SimConfig(record_trajectory=bool(args.plot), substeps=args.substeps)
    t0 = time.perf_counter()
    ev = evaluate(controller, layout, [SquareWave(*n) for n in noise], starts, seed=args.seed, agent=args.agent,
                  setpoint=setpoint, cfg=cfg)
    seconds = time.perf_counter() - t0
    print(outcome_table(ev), file=sys.stderr)
    print(f"{len(starts) * len(noise)} episodes in {seconds:.1f} s", file=sys.stderr)
    if args.plot:
        print(f"wrote {plot_evaluations([ev], args.plot)}", file=sys.stderr)
    doc = ev.to_json()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    else:
        print(json.dumps({k: v for k, v in doc.items() if k != "settings"} | {
            "settings": [{k: v for k, v in s.items() if k != "episodes"} for s in doc["settings"]]}, indent=1))


def cmd_arc(args) -> None:
    import numpy as np

    from .experiments import make_controller
    from .plots import plot_hybrid_arc
    from .sim import SimConfig, SquareWave, evaluate
    from .sim.ics import towards

    layout = _load_layout(args.layout)
    values = [float(v) for v in args.start.split(",")] if args.start else []
    if len(values) not in (2, 3):
        raise MultiHyRLError("--start must be X,Y or X,Y,THETA")
    if len(values) == 2:
        values.append(float(towards(layout.setpoint, np.array([values]))[0]))
    controller = make_controller(args.agent)
    if not hasattr(controller, "summary"):
        raise MultiHyRLError(f"--agent {args.agent}: an arc plot needs a hybrid agent (hybrid, authors-hybrid)")
    ev = evaluate(controller, layout, [SquareWave(*_floats(args.noise, 2, "--noise"))], np.array([values], np.float32),
                  seed=args.seed, agent=args.agent, cfg=SimConfig(record_trajectory=True))
    print(f"wrote {plot_hybrid_arc(ev, args.out)}")


def cmd_experiment(args) -> None:
    from . import experiments

    if args.name == "fig3":
        result = experiments.fig3(args.out, agent=args.agent[0], seed=args.seed)
    else:
        result = experiments.fig6(args.out, agents=tuple(args.agent), seed=args.seed)
    print(Path(result["table"]).read_text())
    print(f"{result['episodes']} episodes in {result['seconds']:.1f} s; wrote {result['figure']}, "
          f"{result['table']}, {result['csv']}")


def cmd_select(args) -> None:
    from .experiments import select_hybrid

    noise = [_floats(n, 2, "--noise") for n in args.noise] if args.noise else None
    rows = select_hybrid(args.pi0, args.pi1, args.layout, **({"noise": noise} if noise else {}), ics=args.ics,
                         seed=args.seed, sets=args.sets, progress=not args.no_progress)
    fields = [k for k in rows[0] if not k.endswith("_sha256")]  # the hashes go to --json only
    print("| " + " | ".join(fields) + " |\n|" + "---|" * len(fields))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in fields) + " |")
    print(f"best: pi0={rows[0]['pi0']} pi1={rows[0]['pi1']} ({rows[0]['failures']} failures)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"command": _command_line(), "layouts": args.layout, "ics": args.ics,
                                               "seed": args.seed, "noise": noise, "sets": args.sets or "shipped",
                                               "rows": rows}, indent=1) + "\n")
        print(f"wrote {args.json}")


def cmd_bench_train(args) -> None:
    from .bench import bench_train

    write_json(bench_train(updates=args.updates, seed=args.seed, config=args.config), args.json)


# ------------------------------------------------------------------------ sets (Sec. 4.2-4.3)
def cmd_critical_points(args) -> None:
    from .artifacts import load_policy
    from .hybrid.critical import CriticalConfig, find_critical_points, save_critical_points
    from .plots import plot_critical_points

    policy = load_policy(args.agent)
    cfg = CriticalConfig() if args.iterations is None else CriticalConfig(n_it=args.iterations)
    result = find_critical_points(policy, cfg, seed=args.seed, progress=not args.no_progress)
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
    built = partition.build(critical["critical_points"], cfg)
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
    setpoint = _floats(args.setpoint, 2, "--setpoint") if args.setpoint else tuple(float(v) for v in layout.setpoint)
    print(f"wrote {plot_sets(load(args.sets), layout, setpoint, args.out)}")


def cmd_bench_sets(args) -> None:
    from .bench import bench_sets

    write_json(bench_sets(layout=args.layout, batch=args.batch), args.json)


def _training_arguments(p, default_out: str | None) -> None:
    """The options every `multihyrl train ...` command shares."""
    p.add_argument("--steps", type=int, help="total env steps (default: the config's, 5,000,000 for paper)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=default_out, required=default_out is None, metavar="DIR")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    p.add_argument("--config", default="paper", help="preset name or a JSON file of PPOConfig fields")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override one PPO field (repeatable)")
    p.add_argument("--checkpoint-every", type=int, default=10, metavar="UPDATES")
    p.add_argument("--snapshot-every", type=int, default=0, metavar="UPDATES",
                   help="also keep the agent every UPDATES updates under DIR/snapshots/ (0: never)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (one log line per update)")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="multihyrl", description="MultiHyRL reference implementation (JAX).")
    parser.add_argument("--version", action="version", version=f"multihyrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    layout = sub.add_parser("layout", help="list, show, validate or generate obstacle layouts")
    lsub = layout.add_subparsers(dest="layout_command", required=True, metavar="ACTION")
    p = lsub.add_parser("list", help="the paper's layouts by name")
    p.set_defaults(func=cmd_layout_list)
    p = lsub.add_parser("show", help="draw a layout, p* and the image footprint at a sample pose")
    p.add_argument("layout", metavar="NAME|FILE")
    p.add_argument("--out", required=True, metavar="PNG")
    p.add_argument("--setpoint", metavar="X,Y", help="set point (default: the layout's)")
    p.add_argument("--pose", metavar="X,Y,THETA", help="sample pose (default: in front of obstacle 1)")
    p.set_defaults(func=cmd_layout_show)
    p = lsub.add_parser("validate", help="check the obstacle properties (O1)-(O3); exit 2 if violated")
    p.add_argument("layout", metavar="NAME|FILE")
    p.add_argument("--setpoint", metavar="X,Y")
    p.set_defaults(func=cmd_layout_validate)
    p = lsub.add_parser("random", help="a seeded random layout satisfying (O1)-(O3), as JSON")
    p.add_argument("--obstacles", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--radius", type=float, default=0.5)
    p.add_argument("--extent", type=float, default=7.0, help="centres in [-extent, extent]^2")
    p.add_argument("--out", metavar="JSON")
    p.set_defaults(func=cmd_layout_random)

    train = sub.add_parser("train", help="train agents with PPO (background-friendly, resumable)")
    tsub = train.add_subparsers(dest="train_command", required=True, metavar="AGENT")
    p = tsub.add_parser("normal", help="the normal agent of Sec. 3.2 in the canonical setting")
    _training_arguments(p, default_out="runs/normal")
    p.set_defaults(func=cmd_train_normal)

    p = tsub.add_parser("hybrid", help="pi_0 / pi_1 of Sec. 4.4, restricted to M^ext_q, from the normal agent")
    p.add_argument("--mode", type=int, choices=[0, 1], required=True, help="q: 0 = M^ext_0 (clockwise), 1 = M^ext_1")
    p.add_argument("--init", default="normal",
                   help="agent to start from (footnote 8), or 'none' for a fresh orthogonal init")
    p.add_argument("--sets", default=None, metavar="FILE", help="default: the shipped sets")
    p.add_argument("--critical-start-fraction", type=_fraction, default=0.0, metavar="F",
                   help="fraction of starts drawn near the critical points (default 0: uniform on M^ext_q, DESIGN.md §6)")
    _training_arguments(p, default_out=None)
    p.set_defaults(func=cmd_train_hybrid)

    check = sub.add_parser("check", help="sanity checks of trained agents")
    csub = check.add_subparsers(dest="check_command", required=True, metavar="AGENT")
    p = csub.add_parser("normal", help="canonical setting, no noise: fraction reaching p*, touching the obstacle")
    p.add_argument("--agent", default="normal", help="shipped agent name or path (default: the shipped normal agent)")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_check_normal)

    p = sub.add_parser("evaluate", help="sample-and-hold closed-loop evaluation under measurement noise (App. B.4)")
    p.add_argument("--layout", required=True, metavar="NAME|FILE")
    p.add_argument("--agent", default="normal", help="shipped agent name or agent file")
    p.add_argument("--noise", action="append", metavar="EPS_P,EPS_XI",
                   help="square-wave noise of eq. 15 (repeatable; default: the paper's four settings)")
    p.add_argument("--ics", default="paper", help="paper | circle:R:N[:PHASE] | grid:XMIN:XMAX:YMIN:YMAX:N | FILE")
    p.add_argument("--setpoint", metavar="X,Y")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--substeps", type=int, default=10, help="event-detection chords per 50 ms hold")
    p.add_argument("--json", metavar="PATH", help="full per-episode results")
    p.add_argument("--plot", metavar="PNG", help="trajectory panels, one per noise setting")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("arc", help="one hybrid episode: trajectory by active policy, q and lambda against time")
    p.add_argument("--layout", required=True, metavar="NAME|FILE")
    p.add_argument("--agent", default="hybrid")
    p.add_argument("--start", required=True, metavar="X,Y[,THETA]", help="default heading: towards p*")
    p.add_argument("--noise", default="0.2,0", metavar="EPS_P,EPS_XI")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="PNG")
    p.set_defaults(func=cmd_arc)

    p = sub.add_parser("experiment", help="reproduce a paper figure with tables")
    p.add_argument("name", choices=["fig3", "fig6"])
    p.add_argument("--agent", action="append", help="agent(s) to run (default: normal)")
    p.add_argument("--out", default="out", metavar="DIR")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("select", help="choose (pi_0, pi_1) among candidates on validation layouts")
    p.add_argument("--pi0", nargs="+", required=True, metavar="AGENT", help="pi_0 candidates (names or files)")
    p.add_argument("--pi1", nargs="+", required=True, metavar="AGENT", help="pi_1 candidates")
    p.add_argument("--layout", nargs="+", required=True, metavar="NAME|FILE",
                   help="validation layouts (keep the reported figure's layouts out); 'validation' and "
                        "'holdout' name the shipped random layouts")
    p.add_argument("--ics", default="circle:7:100", help="paper | circle:R:N[:PHASE] | grid:... | FILE")
    p.add_argument("--noise", action="append", metavar="EPS_P,EPS_XI", help="default: the paper's four settings")
    p.add_argument("--sets", metavar="FILE", help="default: the shipped sets ('authors': theirs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_select)

    p = sub.add_parser("critical-points", help="Algorithm 1: critical points of an agent (canonical setting)")
    p.add_argument("--agent", default="normal")
    p.add_argument("--out", default="out/critical_points.npz", metavar="FILE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iterations", type=int, help="n_it (default 20, DESIGN.md §4)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_critical_points)
    p = sub.add_parser("partition", help="build the extended overlapping sets from critical points (Sec. 4.3)")
    p.add_argument("--critical", default=None, metavar="FILE", help="default: the shipped critical points")
    p.add_argument("--out", default="out/sets.npz", metavar="FILE")
    p.add_argument("--pure-svm", action="store_true",
                   help="the paper's pure SVM labels (default: the rough overlap S1-S3 is kept after smoothing)")
    p.add_argument("--s3-outside-obstacle", action="store_true",
                   help="stop the S3 band at the obstacle, as Sec. 4.3's text says (default: through it, as "
                        "DESIGN.md §5 and the authors' released SVM have it)")
    p.set_defaults(func=cmd_partition)
    sets_p = sub.add_parser("sets", help="inspect the extended overlapping sets")
    ssub = sets_p.add_subparsers(dest="sets_command", required=True, metavar="ACTION")
    p = ssub.add_parser("show", help="draw M_0,l (blue), M_1,l (green), overlap (red), Voronoi boundaries")
    p.add_argument("--layout", required=True, metavar="NAME|FILE")
    p.add_argument("--setpoint", metavar="X,Y")
    p.add_argument("--sets", metavar="FILE", help="default: the shipped sets")
    p.add_argument("--out", required=True, metavar="PNG")
    p.set_defaults(func=cmd_sets_show)

    bench = sub.add_parser("bench", help="throughput benchmarks (JSON)")
    bsub = bench.add_subparsers(dest="bench_command", required=True, metavar="WHAT")
    p = bsub.add_parser("env", help="batched reset+step with images, env-steps/s")
    p.add_argument("--layout", default="paper-8")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--steps", type=int, default=200, help="steps per env in one timed rollout")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_bench_env)
    p = bsub.add_parser("train", help="end-to-end PPO loop with the paper config, env-steps/s")
    p.add_argument("--updates", type=int, default=2, help="PPO updates timed after a warm-up update")
    p.add_argument("--config", default="paper", choices=["paper"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_bench_train)
    p = bsub.add_parser("sets", help="set-membership queries per second (Sets.contains) on a layout")
    p.add_argument("--layout", default="paper-10")
    p.add_argument("--batch", type=int, default=1_000_000)
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_bench_sets)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is cmd_experiment and not args.agent:
        args.agent = ["normal"]
    _enable_compilation_cache()
    try:
        args.func(args)
    except MultiHyRLError as exc:
        print(f"multihyrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("multihyrl: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
