"""MultiHyRL: robust hybrid RL for obstacle avoidance under observation attacks.

Reference implementation of de Priester, Bautista Montesano, Sanfelice and van de Wouw,
"MultiHyRL" (RLJ 2024), in JAX. Subpackages follow the paper:

- `multihyrl.env`      Sec. 3.1: dynamics (eq. 4), observations, reward (eq. 5), functional env
- `multihyrl.layouts`  obstacle layouts and properties (O1)-(O3)
"""

__version__ = "0.1.0"

from .env.gym_adapter import register as _register_gymnasium

_register_gymnasium()
