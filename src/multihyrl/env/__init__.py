"""The bird's-eye-view obstacle-avoidance environment of Sec. 3.1 (eqs. 4-5), in JAX.

Public pure functions (batch over leading axes of position/heading/action; NumPy or JAX in):

- `integrate(position, heading, action, dt) -> (position, heading)`  exact hold of eq. 4
- `observe(layout, setpoint, position, heading) -> (vector, image)`   Sec. 3.1
- `reward(layout, setpoint, position, heading) -> reward`             eq. 5 per step

and the functional environment `reset` / `step` / `step_autoreset` on `EnvState`.
"""

from .core import (
                   EnvParams,
                   EnvState,
                   Observation,
                   StepEnd,
                   batch_step_autoreset,
                   get_obs,
                   heading_towards,
                   initial_state,
                   reset,
                   reset_where_done,
                   sample_annulus,
                   sample_start,
                   select_where,
                   step,
                   step_autoreset,
                   transition,
                   valid_start,
)
from .dynamics import integrate, wrap_angle
from .observation import (
                   error_vector,
                   image_from_terms_batch_last,
                   image_terms,
                   observe,
                   obstacles_in_body_frame,
                   render_image,
                   render_image_batch_last,
                   render_image_batch_last_in_scan,
)
from .reward import barrier, boundary_distance, reward, reward_terms

__all__ = ["EnvParams", "heading_towards", "sample_annulus", "batch_step_autoreset", "reset_where_done",
           "select_where", "EnvState", "Observation", "StepEnd", "get_obs", "initial_state", "reset", "sample_start",
           "step", "step_autoreset", "transition", "valid_start", "integrate", "wrap_angle", "error_vector",
           "obstacles_in_body_frame", "observe", "render_image", "render_image_batch_last",
           "render_image_batch_last_in_scan", "image_terms",
           "image_from_terms_batch_last", "barrier", "boundary_distance", "reward", "reward_terms"]
