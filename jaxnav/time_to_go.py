"""The task's minimum time to the target pose over (x, y, theta), by value iteration: the ceiling's value function.

Not in the paper. ``time_to_go(env, params)`` grids the pose space (x, y over the map; theta over the legal
range (-theta_limit, theta_limit) that Table 4 allows, unwrapped) and solves, for every cell centre, the
fewest env steps to the target pose, moving by the robot's own kinematics:

    V(s) = min over a of  [ j           if the held action a reaches the target pose (Table 4) at step j <= hold
                          [ UNREACHABLE if it first fails (obstacle, off map, theta limit)
                          [ hold + V(s') otherwise, s' the pose after ``hold`` steps (trilinear between cells)

The actions are a lattice of the env's own commands (``lattice_actions``: ``speeds`` linear commands x
``turn_rates`` turn rates, each mapped to (v, omega) as ``NavEnv.step_env`` maps it, wheel limits included),
each held for ``hold`` steps of ``dt`` and integrated with the env's integrator. Sweeps repeat until no value
moves by more than 1e-3 steps (``converged``) or ``max_sweeps`` run out.

**What it assumes.** A pose fails where the Euclidean distance to the nearest obstacle box is below the
collision distance. The lidar's nearest range is never shorter than that distance, so this set holds every
pose the env's lidar test ends (and, between beams, a few it does not): the values are upper bounds in that
respect. Trilinear interpolation blends failing cells' ``UNREACHABLE`` into their neighbours, so poses near
obstacles look slower than they are, and the planner keeps away from walls; in open space it can shorten a
value by a fraction of a cell. (Leaving unreachable corners out of the blend instead, with the other corners'
weights renormalised, makes poses beside a wall look as fast as open space: on the remedy's task the planner
then reached 946 of eval.py's first 1000 starts within 300 steps instead of 995, stopping at wall corners.) The
values are a model's, and the planner that uses them (``jaxnav.planner``, ``method="time-to-go"``) drives the
true env: what it reaches is what the task allows.

Cost: ``(speeds x turn_rates)`` successors of every cell are computed once; a sweep gathers 8 values for
each. The paper's map at the defaults (0.25 m, 0.1 rad: 100 x 100 x 126 cells, 15 actions) holds about
380 MB of successors and takes about 240 sweeps.
"""

from __future__ import annotations

from flax import struct

from jaxnav.env import NavEnv, validate_params
from jaxnav.errors import JaxnavError
from jaxnav.min_time import (DEFAULTS, TOLERANCE, UNREACHABLE, ValueGrid, check_options, fails, in_target,
                             lattice_actions, solve)


@struct.dataclass
class TimeToGo(ValueGrid):
    """The minimum steps to the target pose on a grid over (x, y, theta) (``ValueGrid``; UNREACHABLE where the
    target cannot be reached). ``sweeps`` is how many value-iteration sweeps ran, ``converged`` whether the
    last one moved no value by more than ``TOLERANCE``."""

    sweeps: int = struct.field(pytree_node=False, default=0)
    converged: bool = struct.field(pytree_node=False, default=False)


def time_to_go(env: NavEnv, params, **options) -> TimeToGo:
    """The minimum-time value function of ``params``' task (module docstring). Options, checked by name:
    ``cell`` (m, 0.25), ``heading_cell`` (rad, 0.1), ``speeds`` (3) and ``turn_rates`` (5) of the action
    lattice, ``hold`` (steps each action is held, 2), ``max_sweeps`` (2000)."""
    if not isinstance(env, NavEnv):
        raise JaxnavError(f"env must be a jaxnav NavEnv, got {type(env).__name__}")
    validate_params(params)
    found, sweeps, converged = solve(params, env.integrator, **options)
    return TimeToGo(values=found.values, low=found.low, cell=found.cell, sweeps=sweeps, converged=converged)


__all__ = ["UNREACHABLE", "TOLERANCE", "DEFAULTS", "TimeToGo", "time_to_go", "lattice_actions", "in_target", "fails",
           "check_options"]
