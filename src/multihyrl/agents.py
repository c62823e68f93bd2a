"""The names a user gives on the command line, and what they stand for: agents (`make_controller`:
the shipped policies and the MultiHyRL families of Sec. 4.5 with their options), attacks
(`parse_attack`: `KIND[:EPS_P,EPS_XI]` as `sim` attacks, the learned adversaries included) and the
shipped layout groups (`expand_layouts`). Everything above `sim` that turns a name into an object
comes here, so that no lower module needs to know the zoo.
"""

from __future__ import annotations

import math
from pathlib import Path

from .adversary import learned_attack
from .artifacts import ROOT, load_policy
from .config import PAPER
from .errors import MultiHyRLError
from .hybrid.sets import load as load_sets
from .hybrid.supervisor import E_P_CAP, JUMP_MAPS, TURN_BAND, HybridController, centre_line_of
from .layouts import Layout, SetpointSchedule
from .parsing import noise_budget, number
from .sim import PolicyController
from .sim.attacks import ATTACK_KINDS, box_offsets, search_attack
from .sim.noise import ConstantBias, SquareWave, UniformNoise
from .types import Attack

HYBRID_FAMILIES = {
    # e_p capped at the farthest training start from p* (EnvConfig.start_setpoint_max, docs/METHOD.md §10.2)
    "hybrid": {"pi0": "clutter-pi0", "pi1": "clutter-pi1", "sets": None,
               "e_p_cap": f"{PAPER.start_setpoint_max:g}"},
    "hybrid-one-obstacle": {"pi0": "pi0", "pi1": "pi1", "sets": None},
    "authors-hybrid": {"pi0": "authors-pi0", "pi1": "authors-pi1", "sets": "authors"},
}
"""The shipped MultiHyRL agents by name and the parts each starts from (`make_controller`):
`hybrid` the package default (pi_0 / pi_1 trained among partner obstacles, this project's sets,
e_p capped at the training range), `hybrid-one-obstacle` the default before it (pi_0 / pi_1 trained
on the paper's one-obstacle task), `authors-hybrid` the authors' (docs/ARTIFACTS.md; docs/RESULTS.md)."""

RENAMED = {"hybrid-clutter": "hybrid"}
"""Agent names that changed, old -> new: an old name is refused with its new one."""


def make_controller(agent: str):
    """A controller from an agent name or file: `normal` (or any policy), or a MultiHyRL agent of
    `HYBRID_FAMILIES` (`hybrid`, `hybrid-one-obstacle`, `authors-hybrid`: pi_0, pi_1 and sets under the
    supervisor of Sec. 4.5; `FAMILY@K` its pair at training seed K, `artifacts.SEEDS`), optionally with parts
    replaced:
    `hybrid:pi0=A,pi1=B,sets=FILE,jump=eq11|eq37,hysteresis=on|off,band=BETA,turn_band=RAD,e_p_cap=M`
    (agent names or files, `sets=authors` for the authors' sets, the jump map variant of
    `hybrid.supervisor.JUMP_MAPS`, `hysteresis=off` for the ablation without hysteresis, `band=BETA`
    for the focus rule with an overlap band of BETA metres, docs/METHOD.md §8.1, `turn_band=RAD` for
    the heading error's hysteresis band, §10.1, 0 for the paper's supervisor, and `e_p_cap=METRES`
    for the largest distance to p* the policies see, §10.2, 0 for off)."""
    family = agent.partition(":")[0]
    family, at, seed = family.partition("@")  # `hybrid@K`: the family's pair at training seed K
    if family in RENAMED:
        raise MultiHyRLError(f"--agent {agent}: '{family}' is now called '{RENAMED[family]}' (CHANGELOG.md)")
    if family in HYBRID_FAMILIES:
        seeded = {"pi0": f"{family}@{seed}.pi0", "pi1": f"{family}@{seed}.pi1"} if at else {}
        parts = {"jump": "eq11", "hysteresis": "on", "band": "0", "turn_band": str(TURN_BAND),
                 "e_p_cap": str(E_P_CAP), **HYBRID_FAMILIES[family], **seeded}
        choices = {"jump": JUMP_MAPS, "hysteresis": ("on", "off")}
        usage = (f"expected {family}:pi0=AGENT,pi1=AGENT,sets=FILE,jump={'|'.join(JUMP_MAPS)},"
                 f"hysteresis=on|off,band=METRES,turn_band=RADIANS,e_p_cap=METRES (any subset)")
        options = agent.partition(":")[2]
        given = set()
        for item in options.split(",") if options else ():
            key, eq, value = item.partition("=")
            if key not in parts or not eq or not value or (key in choices and value not in choices[key]):
                raise MultiHyRLError(f"--agent {agent}: {usage}, got '{item}'")
            if key in given:
                raise MultiHyRLError(f"--agent {agent}: '{key}' is given twice")
            given.add(key)
            parts[key] = value
        band = number(parts["band"], f"--agent {agent}: band", minimum=0.0)
        turn_band = number(parts["turn_band"], f"--agent {agent}: turn_band", minimum=0.0, maximum=math.pi)
        e_p_cap = number(parts["e_p_cap"], f"--agent {agent}: e_p_cap", minimum=0.0)
        sets = load_sets(ROOT / "authors" / "sets.npz" if parts["sets"] == "authors" else parts["sets"])
        sets = sets.with_band(band) if band > 0 else sets
        memoryless = parts["hysteresis"] == "off"
        return HybridController(load_policy(parts["pi0"]), load_policy(parts["pi1"]), sets, name=agent,
                                jump=parts["jump"], hysteresis=not memoryless,
                                centre_line=centre_line_of(sets) if memoryless else None, turn_band=turn_band,
                                e_p_cap=e_p_cap)
    return PolicyController(load_policy(agent), name=str(agent))



LAYOUT_GROUPS = ("validation", "holdout")  # shipped random layouts, artifacts/layouts/README.md


def shipped_layout(name: str) -> str:
    """`GROUP/NAME` of a shipped group (`holdout/r8-218`) as its file; any other name as it is. A group's
    name alone is refused where one layout is wanted, naming its members."""
    group, _, member = name.partition("/")
    if group in LAYOUT_GROUPS and member:
        path = ROOT / "layouts" / group / f"{member}.json"
        if not path.is_file():
            members = ", ".join(p.stem for p in sorted((ROOT / "layouts" / group).glob("*.json")))
            raise MultiHyRLError(f"no layout '{member}' in the shipped group '{group}' ({members})")
        return str(path)
    if name in LAYOUT_GROUPS:
        members = ", ".join(f"{name}/{p.stem}" for p in sorted((ROOT / "layouts" / name).glob("*.json")))
        raise MultiHyRLError(f"'{name}' is a group of layouts; name one ({members}), or give the group to "
                             "`experiment robustness --layout` or `select --layout`")
    return name


def expand_layouts(names: list[str]) -> list[str]:
    """Layout names or files, with `validation` / `holdout` standing for the shipped groups and `GROUP/NAME`
    for one of their layouts (`shipped_layout`)."""
    out = []
    for name in names:
        out += ([str(p) for p in sorted((ROOT / "layouts" / name).glob("*.json"))] if name in LAYOUT_GROUPS
                else [shipped_layout(name)])
    return out


def portable_layout_name(name: str) -> str:
    """`name` as an artefact records it: a shipped group's file relative to the package's
    artefacts (`layouts/holdout/r8-218.json`), so that no record carries the install path."""
    path = Path(name)
    return str(path.relative_to(ROOT)) if path.is_absolute() and path.is_relative_to(ROOT) else name


def parse_attack(spec: str, layout: Layout, setpoint: SetpointSchedule | None = None) -> list[Attack]:
    """`KIND[:EPS_P,EPS_XI]` (default budget 0.2,0) as the attack settings it stands for: one for
    most kinds, one `ConstantBias` per corner / edge / face midpoint of the box for `bias`;
    `learned:NAME_OR_DIR` is a trained adversary (`multihyrl.adversary`) at its own budget."""
    kind, _, budget = spec.partition(":")
    if kind not in ATTACK_KINDS:
        raise MultiHyRLError(f"--attack {spec}: expected KIND[:EPS_P,EPS_XI] with KIND one of "
                             f"{', '.join(ATTACK_KINDS)}")
    if kind == "replay":  # the starts come with it: commands read them through `falsify.replay_spec`
        raise MultiHyRLError(f"--attack {spec}: a replay carries its own starts; give it to `evaluate` or "
                             "`animate` as their only --attack")
    if kind == "learned":
        if not budget:
            raise MultiHyRLError(f"--attack {spec}: expected learned:NAME_OR_DIR (e.g. learned:adversary-normal)")
        return [learned_attack(budget, layout, layout.schedule() if setpoint is None else setpoint)]
    eps_p, eps_xi = noise_budget(budget, f"--attack {kind}") if budget else (0.2, 0.0)
    if kind == "square":
        return [SquareWave(eps_p, eps_xi)]
    if kind == "uniform":
        return [UniformNoise(eps_p, eps_xi)]
    if kind == "bias":
        return [ConstantBias(*o) for o in box_offsets(eps_p, eps_xi) or [(0.0, 0.0, 0.0)]]
    return [search_attack(kind, eps_p, eps_xi, layout, layout.schedule() if setpoint is None else setpoint)]
