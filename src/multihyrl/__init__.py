"""MultiHyRL: robust hybrid RL for obstacle avoidance under observation attacks.

Reference implementation of de Priester, Bautista Montesano, Sanfelice and van de Wouw,
"MultiHyRL" (RLJ 2024), in JAX. Modules follow the paper (README, "The pipeline, section by
section", maps each section to its module and command):

- `multihyrl.env`       Sec. 3.1: dynamics (eq. 4), observations, reward (eq. 5), functional env
- `multihyrl.layouts`   obstacle layouts and properties (O1)-(O3)
- `multihyrl.learning`  App. A: the actor-critic and PPO
- `multihyrl.hybrid`    Secs. 4.2-4.5: critical points, sets, pi_0 / pi_1, the supervisor
- `multihyrl.sim`       App. B.4: sample-and-hold evaluation, noise and attacks
- `multihyrl.experiments`, `moving`, `ctf`, `robustness`: the paper's figures and ours
- `multihyrl.reproduce` the whole chain as cached stages
"""

__version__ = "0.1.0"

from .env.gym_adapter import register as _register_gymnasium

_register_gymnasium()
