"""The package's shared vocabulary: what a controller and an attack are, and how an episode ends.

Every closed-loop component meets the simulator (`multihyrl.sim.simulate`, App. B.4) through
the two protocols below, so a new controller or a new attack is one class that implements
them; nothing probes for attributes. Shapes are written with B = episodes in the batch,
H = W = `EnvConfig.n_res`, N = obstacles.

Writing an attack (a pytree whose magnitudes are array leaves, so that many settings run in
one compiled batch)::

    @dataclass(frozen=True)
    class Drift(Attack):
        eps_p: float = 0.1

        def perturbation(self, k, key, position, heading, controller, logic):
            return jnp.stack([self.eps_p, 0.0]), jnp.float32(0.0)

    jax.tree_util.register_dataclass(Drift, data_fields=["eps_p"], meta_fields=[])
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any, NamedTuple, Protocol, runtime_checkable

Array = Any
"""A JAX or NumPy array (shape and dtype written where it is used)."""


ADVERSARY_KINDS = ("sa-rl", "pa-ad")
"""What a learned adversary's policy outputs (`adversary.AdversaryConfig.kind`): the perturbation itself (SA-RL), or a
direction in the victim's action space that a search realises (PA-AD)."""

class EpisodeOutcome(IntEnum):
    """How an evaluation episode ended (docs/METHOD.md §11). RUNNING only while it runs.

    REACHED: entered the set-point ball; SETTLED / STUCK: at the horizon within / beyond the
    settle radius w_bev / 2 of p*; COLLISION: touched an obstacle; OUT_OF_BOUNDS: left the world.
    A success is REACHED or SETTLED.
    """

    RUNNING = 0
    REACHED = 1
    SETTLED = 2
    STUCK = 3
    COLLISION = 4
    OUT_OF_BOUNDS = 5

    @property
    def label(self) -> str:
        """The lower-case name used in tables and JSON (`out_of_bounds`)."""
        return self.name.lower()


OUTCOME_NAMES: tuple[str, ...] = tuple(o.label for o in EpisodeOutcome)
"""Every outcome's label, indexed by its code."""

COUNTED: tuple[EpisodeOutcome, ...] = tuple(o for o in EpisodeOutcome if o is not EpisodeOutcome.RUNNING)
"""The outcomes a finished episode can have, in table order."""

SUCCESSES: tuple[EpisodeOutcome, ...] = (EpisodeOutcome.REACHED, EpisodeOutcome.SETTLED)
FAILURES: tuple[EpisodeOutcome, ...] = (EpisodeOutcome.STUCK, EpisodeOutcome.COLLISION, EpisodeOutcome.OUT_OF_BOUNDS)


class Perceived(NamedTuple):
    """The observation of Sec. 3.1 at the perceived poses, as a controller receives it."""

    vector: Array  # (B, 2) float32: [e_p, e_theta]
    image_t: Array  # (H, W, B) float32 0/1, batch-last (`jnp.moveaxis(image_t, -1, 0)` gives (B, H, W))


@runtime_checkable
class Controller(Protocol):
    """A closed-loop controller of the sample-and-hold loop (App. B.4, eqs. 32 and 36-40).

    It owns a logic state (a pytree with leading axis B; an empty record for a memoryless
    policy), reset per episode by `init` and updated at every sample by `act`. Positions and
    headings passed to `act` are the *perceived* ones (true state plus the attack). A
    controller is a pytree, so `jax.jit` takes it as an argument.
    """

    name: str

    def init(self, keys: Array, position: Array, heading: Array, layout, setpoint: Array) -> Any:
        """Logic state at t = 0. keys (B, 2), position (B, 2), heading (B,), setpoint (2,)."""
        ...

    def act(self, logic: Any, obs: Perceived, position: Array, heading: Array, t: Array, layout,
            setpoint: Array) -> tuple[Array, Any]:
        """(actions (B, 2) in [-1, 1]^2, next logic state) at sample time t."""
        ...

    def summary(self, logic: Any) -> dict[str, Array]:
        """Per-episode statistics of the final logic state, each (B,) (empty for a policy)."""
        ...


class Attack(Protocol):
    """A perturbation m = (dp, dtheta) of the measured pose at every sample (eq. 15, App. B.4).

    The perceived pose is p' = p + dp, theta' = theta + dtheta. `perturbation` sees one
    episode (no batch axis): sample index k, a PRNG key for that sample, the true state, and
    the controller with that episode's logic state, so adaptive (white-box) attacks fit too.
    Subclass it to inherit `label`.
    """

    def perturbation(self, k: Array, key: Array, position: Array, heading: Array, controller: Controller,
                     logic: Any) -> tuple[Array, Array]:
        """(dp (2,) float32, dtheta () float32)."""
        ...

    @property
    def label(self) -> str:
        """A short name with its magnitudes, for tables and figure titles."""
        return type(self).__name__
