"""Deterministic evaluation of trained runs (paper section 4.2, SPEC section 7), beside the classical floor.

Each run's policy drives one episode from the start pose with the deterministic action tanh(mean)
(``jaxnav.rollout.make_episode``), vmapped over the runs axis (reward variants x seeds); the trajectory
of poses, lidar scans, actions and rewards is recorded. Optionally each policy also drives episodes from
random collision-free start poses, to show whether it generalises or memorised one route. The go-to-pose
controller (``jaxnav.controller.GoToPose``) drives the same episodes as the floor a policy should clear.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from jaxnav.controller import GoToPose
from jaxnav.experiment.build import Experiment
from jaxnav.policy import actor_policy
from jaxnav.rollout import controller_policy, episode_program, episodes_per_run

# The classical floor evaluated beside the learned policies (jaxnav.controller.GoToPose).
BASELINE_NAME = "go-to-pose"


@dataclass
class Rollouts:
    """Recorded deterministic episodes, one per run (leading axis), time axis of ``max_steps + 1`` poses."""

    labels: tuple[tuple[str, int], ...]
    poses: np.ndarray  # (R, T + 1, 3): the start pose, then the pose after each step (held after the end)
    ranges: np.ndarray  # (R, T + 1, B) lidar scan at each pose
    actions: np.ndarray  # (R, T, 2) applied (v, omega); zero after the end
    rewards: np.ndarray  # (R, T); zero after the end
    steps: np.ndarray  # (R,) steps taken until the episode ended
    done_reason: np.ndarray  # (R,) index into DONE_REASONS
    dt: float

    @property
    def final_pose(self) -> np.ndarray:
        """(R, 3) pose at the end of each episode."""
        return self.poses[np.arange(len(self.steps)), self.steps]

    @property
    def episode_return(self) -> np.ndarray:
        """(R,) undiscounted return of each episode."""
        return self.rewards.sum(axis=-1)

    def trajectory(self, i: int) -> np.ndarray:
        """(steps + 1, 3) poses of run ``i`` up to the end of its episode."""
        return self.poses[i, : int(self.steps[i]) + 1]


def rollouts_from(out: dict, labels, dt: float) -> Rollouts:
    """Rollouts from a vmapped ``make_episode(record=True)`` output."""
    out = jax.device_get(out)
    return Rollouts(labels=tuple(labels), poses=np.asarray(out["poses"], np.float64),
                    ranges=np.asarray(out["ranges"], np.float64), actions=np.asarray(out["actions"], np.float64),
                    rewards=np.asarray(out["rewards"], np.float64), steps=np.asarray(out["steps"], np.int64),
                    done_reason=np.asarray(out["done_reason"], np.int64), dt=float(dt))


def batched_env_params(exp: Experiment):
    """The per-run environment parameters the runs trained with (reward weights differ along axis 0)."""
    return jax.device_get(exp.trainer.inputs.env_params)


def evaluate(exp: Experiment, states) -> Rollouts:
    """One deterministic episode per run from the configured start pose, vmapped over runs (SPEC 7)."""
    params = batched_env_params(exp)
    actor_params = jax.device_get(states.learner.actor_params)
    program = episode_program(exp.env, actor_policy(exp.trainer.actor), exp.config.max_steps, True, True, 0)
    out = program(actor_params, params, params.start)
    return rollouts_from(out, exp.spec.labels, exp.config.dt)


def evaluate_starts(exp: Experiment, states, start_poses: np.ndarray) -> dict:
    """Deterministic episodes of every run from every pose in ``start_poses`` (vmapped over runs x starts)."""
    return episodes_per_run(exp.env, actor_policy(exp.trainer.actor), exp.config.max_steps,
                            jax.device_get(states.learner.actor_params), batched_env_params(exp), start_poses)


def baseline_controller(exp: Experiment) -> GoToPose:
    """The go-to-pose controller for the robot and observation the runs trained (it commands a forward-only
    robot too)."""
    return GoToPose.for_env(exp.env, exp.params)


def evaluate_controller(exp: Experiment, controller, start_poses: np.ndarray | None = None):
    """The controller's episode from the configured start under the first run's reward (a Rollouts of one),
    and its outcomes from ``start_poses`` in ``evaluate_starts``' layout (None when there are none)."""
    params = jax.tree_util.tree_map(lambda x: x[0], batched_env_params(exp))
    act = controller_policy(controller)
    program = episode_program(exp.env, act, exp.config.max_steps, True, True, (None, None, 0))
    out = program(None, params, params.start[None])
    rollout = rollouts_from(out, [(BASELINE_NAME, 0)], exp.config.dt)
    if start_poses is None or len(start_poses) == 0:
        return rollout, None
    one_run = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], params)
    return rollout, episodes_per_run(exp.env, act, exp.config.max_steps, None, one_run, start_poses, policy_axis=None)


__all__ = ["BASELINE_NAME", "Rollouts", "rollouts_from", "batched_env_params", "evaluate", "evaluate_starts",
           "baseline_controller", "evaluate_controller"]
