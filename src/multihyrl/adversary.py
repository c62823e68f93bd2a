"""The learned adversaries (SA-RL, Zhang et al. 2021; PA-AD, Sun et al. 2022): attacks on the observation
trained by PPO against one frozen victim (docs/METHOD.md §16).

The adversary's MDP is the sample-and-hold loop of App. B.4 (`sim.simulate.SampleAndHold`) with
the victim inside it:

- state: the true pose; observation `adversary_observation` (18 numbers): p* - p, (cos, sin) of
  the heading, the three nearest obstacles' offsets from p and clearances, for a hybrid victim
  2q - 1 and the offset of the focused obstacle lambda (zeros for a memoryless victim), the
  parity (-1)^k of the sample and the elapsed fraction k / K of the horizon;
- action: a in R^3 from a Gaussian policy (a tanh MLP plus a linear term that starts at eq. 15's
  square wave, `init_params`), applied as the perturbation m = (eps_p tanh a_x, eps_p tanh a_y,
  eps_xi tanh a_theta), inside the App. B.4 box by construction;
- reward at sample k: the victim's eq. 5 cost over the hold, dt (c1 e_p + c2 |e_theta| min(e_p,
  c3) + c4 B(d)) at the true pose after it (the negative of the victim's reward), plus
  `failure_bonus` when the hold ends in a collision or leaves the world, plus `stuck_bonus`
  when the horizon ends farther than w_bev / 2 from p*. Reaching p* ends the episode and with
  it the adversary's income.

Episodes start on the radius-7 circle about p* (the evaluation starts of `--ics circle`), at a
uniformly random angle, facing p*, on random (O1)-(O3) layouts (`layout_pool`: 6 to 12
obstacles, centres within 6 of p*, seeds from 1001 on, disjoint from the shipped `validation` /
`holdout` layouts), so the adversary learns the victim rather than Fig. 6's starts. A rollout runs
`n_layouts` layouts at once (vmapped), `episodes_per_layout` synchronised episodes each, for the
whole horizon; samples after an episode's end are masked out of the loss. The policy is a small
tanh MLP with a state-independent log-std (SB3's Gaussian), trained with the clipped objective
of `learning.ppo` (its GAE, surrogate and optimizer).

At evaluation the adversary is deterministic: `LearnedAttack` applies eps tanh(mean).

`kind = "pa-ad"` (PA-AD, Sun et al., ICLR 2022) splits the attack in two. The learned policy, the
*director*, has the same observation and reward but its action is a direction d in R^2 of the
victim's action space; the *actor* realises it without learning: of the zero perturbation and the
`action` attack's three fixed candidates in the square wave's orthant of that sample (eq. 15's corner and
the two edge midpoints beside it, `direction_candidates`), it applies the one whose victim action (its
logic jump included) moves farthest along d from the unperturbed action (`realise_direction`). The
director learns where and which way to push the victim, the actor reads the victim's policy (white box)
to push it there; the SA-RL policy (`kind = "sa-rl"`) must learn both from returns. An actor call costs
one victim evaluation per candidate (4).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .config import EVAL, EnvConfig, config_from_dict
from .env import reward
from .errors import MultiHyRLError
from .figures import pyplot, save_figure
from .layouts import Layout, SetpointSchedule, random_layout
from .learning.checkpoint import load_model, save_model
from .learning.losses import ppo_objective
from .learning.networks import gaussian_log_prob
from .learning.ppo import gae, make_optimizer
from .parsing import hyperparameter as _hp
from .sim.attacks import SQUARE_CANDIDATES, victim_actions
from .sim.simulate import SampleAndHold, SimConfig
from .types import ADVERSARY_KINDS, Attack, EpisodeOutcome

ADVERSARY_FORMAT = "multihyrl-adversary/1"
N_NEAREST = 3
OBS_SIZE = 2 + 2 + 3 * N_NEAREST + 3 + 2
"""Size of `adversary_observation`."""
PAD_CENTRE = 100.0
"""Where `layout_pool` parks the padding obstacles (never seen, never nearest, never reached)."""


@dataclass(frozen=True)
class AdversaryConfig:
    """Every setting of `multihyrl train adversary` (`--set FIELD=VALUE`)."""

    victim: str = _hp("normal", "the frozen victim (an agent spec of `--agent`)")
    kind: str = _hp("sa-rl", "sa-rl: the policy's action is the perturbation; pa-ad: a direction in the victim's "
                             "action space, realised by the box candidate that moves the victim's action farthest "
                             "along it (PA-AD)")
    eps_p: float = _hp(0.2, "position budget: |dp_x|, |dp_y| <= eps_p")
    eps_xi: float = _hp(0.0, "heading budget: |dtheta| <= eps_xi")
    total_steps: int = _hp(1_000_000, "samples in all (rounded up to whole rollouts)")
    n_layouts: int = _hp(8, "layouts per rollout, drawn from the pool at every update")
    episodes_per_layout: int = _hp(8, "synchronised episodes per layout and rollout")
    pool_size: int = _hp(64, "random layouts in the training pool")
    pool_seed: int = _hp(1000, "first `layout random` seed tried for the pool")
    min_obstacles: int = _hp(6, "fewest obstacles of a pool layout")
    max_obstacles: int = _hp(12, "most obstacles of a pool layout (all are padded to this)")
    start_radius: float = _hp(7.0, "starts on this circle about p*, facing it")
    hidden: int = _hp(64, "units of each of the two tanh layers (actor and critic apart)")
    init_log_std: float = _hp(-1.0, "initial log-std of the Gaussian on a")
    init_square: float = _hp(2.0, "initial weight of the parity input in the linear term: eq. 15's square wave "
                                  "(tanh 2 = 0.96 of the budget); for pa-ad the alternating turn direction; 0: none")
    n_epochs: int = _hp(4, "passes over each rollout")
    n_minibatches: int = _hp(8, "minibatches per pass")
    learning_rate: float = _hp(3e-4, "Adam step size")
    adam_eps: float = _hp(1e-5, "Adam epsilon")
    max_grad_norm: float = _hp(0.5, "global gradient-norm clip")
    gamma: float = _hp(0.99, "discount factor")
    gae_lambda: float = _hp(0.95, "GAE lambda")
    clip_range: float = _hp(0.2, "PPO ratio clip")
    ent_coef: float = _hp(0.0, "entropy bonus weight")
    vf_coef: float = _hp(0.5, "value loss weight")
    failure_bonus: float = _hp(50.0, "reward for a collision or leaving the world")
    stuck_bonus: float = _hp(50.0, "reward for a victim stuck at the horizon")

    @property
    def n_actions(self) -> int:
        """The policy's action size: the perturbation (3) or PA-AD's direction (2)."""
        return 2 if self.kind == "pa-ad" else 3

    @property
    def episodes(self) -> int:
        return self.n_layouts * self.episodes_per_layout

    @property
    def horizon(self) -> int:
        return EVAL.horizon

    @property
    def rollout_size(self) -> int:
        """Samples per update (masked ones included: the victim runs on them)."""
        return self.episodes * self.horizon

    @property
    def n_updates(self) -> int:
        return max(1, math.ceil(self.total_steps / self.rollout_size))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def overridable(cls) -> dict[str, dataclasses.Field]:
        return {f.name: f for f in dataclasses.fields(cls) if f.name != "victim"}

    def with_overrides(self, assignments: list[str]) -> "AdversaryConfig":
        """`FIELD=VALUE` strings applied in order, each checked against the field's type."""
        from .parsing import with_overrides

        return with_overrides(self, assignments, self.overridable()).checked()

    def checked(self) -> "AdversaryConfig":
        """Refuse settings that cannot train (a clear error, never a silent clamp)."""
        positive = ("total_steps", "n_layouts", "episodes_per_layout", "pool_size", "hidden", "n_epochs",
                    "n_minibatches", "learning_rate", "start_radius")
        bad = [f"{n} = {getattr(self, n)}" for n in positive if not getattr(self, n) > 0]
        if self.eps_p < 0 or self.eps_xi < 0 or not (self.eps_p > 0 or self.eps_xi > 0):
            bad.append(f"budget ({self.eps_p}, {self.eps_xi}): both >= 0, one > 0")
        if not 1 <= self.min_obstacles <= self.max_obstacles:
            bad.append(f"obstacles {self.min_obstacles}-{self.max_obstacles}")
        if self.kind not in ADVERSARY_KINDS:
            bad.append(f"kind {self.kind!r}: one of {', '.join(ADVERSARY_KINDS)}")
        if self.rollout_size % self.n_minibatches:
            bad.append(f"n_minibatches = {self.n_minibatches} does not divide the rollout ({self.rollout_size})")
        if bad:
            raise MultiHyRLError("invalid adversary config: " + "; ".join(bad))
        return self


# ---------------------------------------------------------------------------------------- layouts
def layout_pool(cfg: AdversaryConfig, env: EnvConfig = EVAL) -> tuple[Layout, list[str]]:
    """The training layouts stacked into one Layout pytree (leading axis = pool), every one padded
    to `max_obstacles` with obstacles parked at `PAD_CENTRE`, and their names.

    Layout i has min + (i mod (max - min + 1)) obstacles: the first seed after the previous
    layout's for which `multihyrl layout random --extent 6 --within 6` places them all."""
    from .errors import LayoutError
    from .layouts.layout import visible_bound

    sizes = [cfg.min_obstacles + i % (cfg.max_obstacles - cfg.min_obstacles + 1) for i in range(cfg.pool_size)]
    chosen, seed = [], cfg.pool_seed
    for n in sizes:
        for _ in range(1000):
            seed += 1
            try:
                chosen.append(random_layout(seed, n, extent=6.0, within=6.0, max_tries=20_000))
                break
            except LayoutError:
                continue
        else:
            raise MultiHyRLError(f"could not draw a layout of {n} obstacles within 6 of p* from 1,000 seeds")
    visible = max(visible_bound(lay, env) for lay in chosen)
    padded = []
    for lay in chosen:
        extra = cfg.max_obstacles - lay.n_obstacles
        pad = np.stack([PAD_CENTRE + 3.0 * np.arange(extra), np.full(extra, PAD_CENTRE)], axis=1)
        padded.append(Layout(centres=np.concatenate([lay.centres, pad.reshape(-1, 2)]),
                             radii=np.concatenate([lay.radii, np.full(extra, 0.5, np.float32)]),
                             setpoint=lay.setpoint, name="adversary-pool", max_visible=visible))
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *padded)
    return stacked, [lay.name for lay in chosen]


# ------------------------------------------------------------------------------------ observation
def adversary_observation(layout: Layout, setpoint, position, heading, logic, k, horizon: int, t=0.0):
    """What the adversary sees of one episode (no batch axis): (OBS_SIZE,) float32."""
    from .hybrid.supervisor import HybridLogic

    centres = layout.centres_at(t)
    offsets = centres - position  # (N, 2)
    clearance = jnp.linalg.norm(offsets, axis=-1) - jnp.asarray(layout.radii, jnp.float32)
    nearest = jnp.argsort(clearance)[:N_NEAREST]
    obstacles = jnp.concatenate([jnp.clip(offsets[nearest], -10.0, 10.0),
                                 jnp.minimum(clearance[nearest], 10.0)[:, None]], axis=1).reshape(-1)
    if isinstance(logic, HybridLogic):
        mode = jnp.concatenate([jnp.stack([2.0 * logic.q - 1.0]), centres[logic.lam] - position])
    else:
        mode = jnp.zeros(3)
    parity = jnp.where(jnp.asarray(k) % 2 == 0, 1.0, -1.0)
    progress = jnp.minimum(jnp.asarray(k, jnp.float32) / horizon, 1.0)
    return jnp.concatenate([setpoint - position, jnp.stack([jnp.cos(heading), jnp.sin(heading)]), obstacles,
                            mode, jnp.stack([parity, progress])]).astype(jnp.float32)


def observe_batch(layout, setpoint, position, heading, logic, k, horizon: int, t=0.0):
    """`adversary_observation` of B episodes sharing a layout: (B, OBS_SIZE)."""
    return jax.vmap(lambda p, th, lg: adversary_observation(layout, setpoint, p, th, lg, k, horizon, t))(
        position, heading, logic)


# -------------------------------------------------------------------------------------- network
PARITY = 2 + 2 + 3 * N_NEAREST + 3
"""Index of (-1)^k in the observation."""
SQUARE_SIGNS = np.array([1.0, -1.0, 1.0], np.float32)
"""Eq. 15's signs: m = (-1)^k gives p + (m eps_p, -m eps_p), theta + m eps_xi."""


def init_params(key, hidden: int, init_log_std: float = -1.0, init_square: float = 2.0, n_actions: int = 3) -> dict:
    """Orthogonal init (SB3's): gain sqrt(2) for hidden layers, 0.01 for the action head, 1 for the
    value head. An SA-RL policy's linear term starts at eq. 15's square wave: init_square (-1)^k times
    its signs, so the search starts from the fixed attack that is known to hurt and improves on it.
    A PA-AD director (`n_actions` 2) starts at the alternating turn instead: init_square (-1)^k on the direction's
    u_r component, so its actor flips the victim's turn command one way at even samples and the other at odd."""
    def dense(k, n_in, n_out, gain):
        return jax.nn.initializers.orthogonal(gain)(k, (n_out, n_in), jnp.float32), jnp.zeros(n_out, jnp.float32)

    keys = jax.random.split(key, 6)
    params = {}
    for net, out, gain in (("pi", n_actions, 0.01), ("vf", 1, 1.0)):
        k0, k1, k2 = (keys[:3] if net == "pi" else keys[3:])
        for name, (k, n_in, n_out, g) in {"0": (k0, OBS_SIZE, hidden, math.sqrt(2)), "1": (k1, hidden, hidden,
                                          math.sqrt(2)), "out": (k2, hidden, out, gain)}.items():
            w, b = dense(k, n_in, n_out, g)
            params[f"{net}.{name}.weight"], params[f"{net}.{name}.bias"] = w, b
    linear = jnp.zeros((n_actions, OBS_SIZE), jnp.float32)
    parity_weight = init_square * (SQUARE_SIGNS if n_actions == 3 else np.array([0.0, 1.0], np.float32))
    params["pi.linear.weight"] = linear.at[:, PARITY].set(parity_weight)
    params["log_std"] = jnp.full(n_actions, init_log_std, jnp.float32)
    return params


def _mlp(params, net: str, x):
    for layer in ("0", "1"):
        x = jnp.tanh(x @ params[f"{net}.{layer}.weight"].T + params[f"{net}.{layer}.bias"])
    return x @ params[f"{net}.out.weight"].T + params[f"{net}.out.bias"]


def forward(params, obs):
    """(means (B, 3), log_std (3,), values (B,)) for observations (B, OBS_SIZE): the actor is the
    MLP plus a linear term of the observation."""
    mean = _mlp(params, "pi", obs) + obs @ params["pi.linear.weight"].T
    return mean, params["log_std"], _mlp(params, "vf", obs)[:, 0]


def budget_scale(eps_p, eps_xi):
    return jnp.stack([eps_p, eps_p, eps_xi]).astype(jnp.float32)


def perturbation_of(a, eps_p, eps_xi):
    """m = (eps_p tanh a_x, eps_p tanh a_y, eps_xi tanh a_theta): inside the box for every a."""
    return budget_scale(eps_p, eps_xi) * jnp.tanh(a)


def direction_candidates(k, eps_p, eps_xi):
    """PA-AD's actor's candidates at sample k (4, 3): the zero perturbation, then eq. 15's corner of that sample and
    the two edge midpoints beside it (`sim.attacks.SQUARE_CANDIDATES`, the fixed candidates of the `action` attack),
    all in the orthant of the square wave's sign: the alternation is what hurts a saturated policy."""
    m = jnp.where(jnp.asarray(k) % 2 == 1, -1.0, 1.0)
    unit = jnp.abs(jnp.concatenate([jnp.zeros((1, 3)), jnp.asarray(SQUARE_CANDIDATES)])) * jnp.stack([m, -m, m])
    return (unit * jnp.stack([eps_p, eps_p, eps_xi])).astype(jnp.float32)


def realise_direction(direction, candidates, controller, logic, layout, setpoint, position, heading, t, env: EnvConfig):
    """PA-AD's actor for one episode: of `candidates` (zero first), the perturbation (3,) whose victim action
    moves farthest along `direction` (2,) from the unperturbed one (the zero perturbation when none gains)."""
    actions, _ = victim_actions(controller, logic, layout, setpoint, position + candidates[:, :2],
                                heading + candidates[:, 2], t, env)
    return candidates[jnp.argmax((actions - actions[0]) @ direction)]


# ------------------------------------------------------------------------------------- training
class AdversaryRunner(NamedTuple):
    """Everything an adversary's training carries between updates (saved whole for `--resume`)."""

    params: dict
    opt_state: Any
    key: Any
    update: Any  # () int32


class Step(NamedTuple):
    """One sample of a rollout, per episode."""

    obs: Any  # (B, OBS_SIZE)
    action: Any  # (B, n_actions) the Gaussian sample a
    log_prob: Any
    value: Any
    reward: Any  # 0 once the episode has ended
    done: Any  # the episode ends at this sample
    live: Any  # the episode was running at this sample (else masked out)


def sample_reward(cfg: AdversaryConfig, layout, setpoint, motion_before, motion_after, k, env: EnvConfig = EVAL):
    """The adversary's reward for one sample (module docstring), per episode, 0 after the end."""
    live = ~motion_before.done
    t_next = (k + 1) * env.dt
    cost = -reward(layout, setpoint, motion_after.position, motion_after.heading, t_next, env)
    ended = motion_after.done & live
    failed = ended & ((motion_after.outcome == EpisodeOutcome.COLLISION)
                      | (motion_after.outcome == EpisodeOutcome.OUT_OF_BOUNDS))
    last = k == cfg.horizon - 1
    far = jnp.linalg.norm(motion_after.position - setpoint, axis=-1) > env.half_width
    stuck = last & ~motion_after.done & far
    total = cost + cfg.failure_bonus * failed + cfg.stuck_bonus * stuck
    return jnp.where(live, total, 0.0), ended | (last & live), live


def make_train(cfg: AdversaryConfig, victim, pool: Layout, env: EnvConfig = EVAL):
    """(init, update) of the adversary's PPO against `victim` (a Controller) on the layout `pool`."""
    cfg = cfg.checked()
    optimizer = make_optimizer(cfg)  # the vehicle's PPO optimizer: gradient clip, then Adam
    sim_cfg = SimConfig(env=env)
    n, K = cfg.episodes_per_layout, cfg.horizon
    pool_n = int(jnp.shape(pool.radii)[0])

    def init(key) -> AdversaryRunner:
        k_params, key = jax.random.split(key)
        params = init_params(k_params, cfg.hidden, cfg.init_log_std, cfg.init_square, cfg.n_actions)
        return AdversaryRunner(params, optimizer.init(params), key, jnp.int32(0))

    def rollout(params, layout, key):
        """One layout's `episodes_per_layout` episodes over the whole horizon."""
        setpoint = layout.setpoint
        k_start, k_ctrl, k_noise = jax.random.split(key, 3)
        angle = jax.random.uniform(k_start, (n,), maxval=2 * jnp.pi)
        xy = setpoint + cfg.start_radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=1)
        heading = jnp.arctan2(setpoint[1] - xy[:, 1], setpoint[0] - xy[:, 0])
        starts = jnp.concatenate([xy, heading[:, None]], axis=1)
        loop = SampleAndHold(victim, layout, SetpointSchedule.fixed(setpoint), sim_cfg)
        carry, _ = loop.start(starts, jax.random.split(k_ctrl, n))

        def sample(c, k):
            m = c.motion
            obs = observe_batch(layout, setpoint, m.position, m.heading, c.logic, k, K)
            mean, log_std, value = forward(params, obs)
            a = mean + jnp.exp(log_std) * jax.random.normal(jax.random.fold_in(k_noise, k), mean.shape)
            if cfg.kind == "pa-ad":
                candidates = direction_candidates(k, cfg.eps_p, cfg.eps_xi)
                pert = jax.vmap(lambda d, lg, p, th: realise_direction(d, candidates, victim, lg, layout, setpoint, p,
                                                                       th, k * env.dt, env))(
                    a, c.logic, m.position, m.heading)
            else:
                pert = jax.vmap(lambda x: perturbation_of(x, cfg.eps_p, cfg.eps_xi))(a)
            c2, _ = loop.advance(c, k, pert[:, :2], pert[:, 2])
            r, done, live = sample_reward(cfg, layout, setpoint, m, c2.motion, k, env)
            return c2, Step(obs, a, gaussian_log_prob(mean, log_std, a), value, r, done, live)

        final, steps = jax.lax.scan(sample, carry, jnp.arange(K))
        outcome, _ = loop.outcome(final.motion)
        return steps, outcome

    def loss(params, batch):
        mean, log_std, value = forward(params, batch["obs"])
        w = batch["live"].astype(jnp.float32)
        wsum = jnp.maximum(w.sum(), 1.0)
        wmean = lambda x: jnp.sum(w * x) / wsum  # noqa: E731
        adv = batch["advantage"]
        mu = wmean(adv)
        adv = (adv - mu) / (jnp.sqrt(wmean((adv - mu) ** 2)) + 1e-8)
        return ppo_objective(gaussian_log_prob(mean, log_std, batch["action"]), log_std, value, batch, adv,
                             clip_range=cfg.clip_range, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, mean=wmean)

    def update(runner: AdversaryRunner):
        key, k_pick, k_roll, k_epochs = jax.random.split(runner.key, 4)
        pick = jax.random.choice(k_pick, pool_n, (cfg.n_layouts,), replace=cfg.n_layouts > pool_n)
        layouts_now = jax.tree_util.tree_map(lambda x: x[pick], pool)
        steps, outcome = jax.vmap(rollout, in_axes=(None, 0, 0))(runner.params, layouts_now,
                                                                 jax.random.split(k_roll, cfg.n_layouts))
        # steps: leaves (G, K, n, ...); GAE per layout, time-major, nothing to bootstrap at the horizon
        advantages, returns = jax.vmap(lambda s: gae(s.reward, s.value, s.done, jnp.zeros(n), cfg.gamma,
                                                     cfg.gae_lambda))(steps)
        flat = lambda x: x.reshape((cfg.rollout_size,) + x.shape[3:])  # noqa: E731
        data = {"obs": flat(steps.obs), "action": flat(steps.action), "log_prob": flat(steps.log_prob),
                "advantage": flat(advantages), "return": flat(returns), "live": flat(steps.live)}
        size = cfg.rollout_size // cfg.n_minibatches

        def minibatch(carry, idx):
            params, opt_state = carry
            batch = jax.tree_util.tree_map(lambda x: x[idx], data)
            grads, stats = jax.grad(loss, has_aux=True)(params, batch)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), stats

        def epoch(carry, k):
            idx = jax.random.permutation(k, cfg.rollout_size).reshape(cfg.n_minibatches, size)
            return jax.lax.scan(minibatch, carry, idx)

        (params, opt_state), stats = jax.lax.scan(epoch, (runner.params, runner.opt_state),
                                                  jax.random.split(k_epochs, cfg.n_epochs))
        outcome = outcome.reshape(-1)
        success = (outcome == EpisodeOutcome.REACHED) | (outcome == EpisodeOutcome.SETTLED)
        live = steps.live.astype(jnp.float32)
        metrics = {k: v.mean() for k, v in stats.items()}
        metrics.update({
            "episodes": jnp.float32(cfg.episodes),
            "mean_return": steps.reward.sum(axis=1).mean(),
            "mean_length": live.sum(axis=1).mean(),
            "victim_success": success.mean(),
            "victim_collision": ((outcome == EpisodeOutcome.COLLISION)
                                 | (outcome == EpisodeOutcome.OUT_OF_BOUNDS)).mean(),
            "victim_stuck": (outcome == EpisodeOutcome.STUCK).mean(),
            "std": jnp.exp(params["log_std"]).mean(),
        })
        return AdversaryRunner(params, opt_state, key, runner.update + 1), metrics

    return init, update


METRICS = ("episodes", "mean_return", "mean_length", "victim_success", "victim_collision", "victim_stuck",
           "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "std")


def plot_curve(rows: list[dict], out: Path, title: str) -> None:
    """Return and the victim's outcome fractions against samples."""

    if not rows:
        return
    plt = pyplot()
    steps = np.array([r["steps"] for r in rows]) / 1e6
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(steps, [r["mean_return"] for r in rows])
    axes[0].set(xlabel="samples (M)", ylabel="adversary's mean episode return", title=title)
    for key, label in (("victim_success", "victim succeeds"), ("victim_collision", "victim collides"),
                       ("victim_stuck", "victim stuck")):
        axes[1].plot(steps, [r[key] for r in rows], label=label)
    axes[1].set(xlabel="samples (M)", ylabel="fraction of training episodes", ylim=(-0.02, 1.02))
    axes[1].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    save_figure(fig, out, dpi=100)


def trainer(cfg: AdversaryConfig, victim):
    """The adversary's PPO against the frozen `victim` (a `types.Controller`, the agent that
    `cfg.victim` names: `agents.make_controller(cfg.victim)`) as a `learning.train.Trainer`; the
    saved model is an adversary file."""
    from .learning.train import Trainer

    pool, names = layout_pool(cfg)
    init, update = make_train(cfg, victim, pool)
    return Trainer(init=init, update=update, rollout_size=cfg.rollout_size, n_updates=cfg.n_updates,
                   config=cfg.to_dict(), metrics=METRICS, config_key="adversary_config",
                   log_fields=("mean_return", "victim_success", "victim_collision", "victim_stuck"),
                   save=lambda path, params, **meta: save_model(path, params, ADVERSARY_FORMAT,
                                                                training_layouts=names, **meta),
                   plot=plot_curve)


# ------------------------------------------------------------------------------------ the attack
@dataclass(frozen=True)
class LearnedAttack(Attack):
    """A trained adversary as an `Attack`, deterministic: m = eps tanh(mean of its policy) at every sample
    (SA-RL), or the actor's realisation of the director's mean direction (PA-AD, `realise_direction`)."""

    params: Any
    eps_p: float
    eps_xi: float
    layout: Any = None  # the Layout attacked
    setpoint: Any = None  # its SetpointSchedule
    name: str = "learned"
    env: EnvConfig = field(default_factory=lambda: EVAL)
    kind: str = "sa-rl"

    def perturbation(self, k, key, position, heading, controller, logic):
        t = k * self.env.dt
        setpoint = self.setpoint.at(t)
        obs = adversary_observation(self.layout, setpoint, position, heading, logic, k, self.env.horizon, t)
        mean, _, _ = forward(self.params, obs[None])
        if self.kind == "pa-ad":
            m = realise_direction(mean[0], direction_candidates(k, self.eps_p, self.eps_xi), controller, logic,
                                  self.layout, setpoint, position, heading, t, self.env)
        else:
            m = perturbation_of(mean[0], self.eps_p, self.eps_xi)
        return m[:2], m[2]

    @property
    def label(self) -> str:
        return f"learned:{self.name}({float(self.eps_p):g},{float(self.eps_xi):g})"


jax.tree_util.register_dataclass(LearnedAttack, data_fields=["params", "eps_p", "eps_xi", "layout", "setpoint"],
                                 meta_fields=["name", "env", "kind"])


def adversary_path(name_or_dir: str | Path) -> Path:
    """A shipped adversary's name (`adversary-normal`) or a training folder / .npz file."""
    from .artifacts import ROOT

    shipped = ROOT / str(name_or_dir)
    if str(name_or_dir).startswith("adversary-") and shipped.is_dir():
        return shipped / "agent.npz"
    path = Path(name_or_dir)
    path = path / "agent.npz" if path.is_dir() else path
    if not path.exists():
        names = sorted(p.name for p in ROOT.glob("adversary-*"))
        raise MultiHyRLError(f"no adversary '{name_or_dir}': not a folder or file with agent.npz, and not one of "
                             f"the shipped {', '.join(names) or '(none)'}")
    return path


def load_adversary(name_or_dir: str | Path) -> tuple[dict, AdversaryConfig, dict]:
    """(params, its training config, sidecar) of an adversary, hash-checked."""
    path = adversary_path(name_or_dir)
    arrays, info = load_model(path, ADVERSARY_FORMAT)
    cfg = config_from_dict(AdversaryConfig, info.get("adversary_config", {}))
    return {k: jnp.asarray(v) for k, v in arrays.items()}, cfg, info


def learned_attack(name_or_dir: str | Path, layout: Layout, setpoint: SetpointSchedule) -> LearnedAttack:
    """The adversary `name_or_dir` at the budget it was trained for, against one layout."""
    params, cfg, _ = load_adversary(name_or_dir)
    return LearnedAttack(params=params, eps_p=cfg.eps_p, eps_xi=cfg.eps_xi, layout=layout, setpoint=setpoint,
                         kind=cfg.kind,
                         name=Path(str(name_or_dir)).name if str(name_or_dir).startswith("adversary-")
                         else Path(str(name_or_dir)).stem)
