"""The SAC training loop on the device: env, replay buffer and updates in one compiled loop.

The loop is a ``lax.while_loop`` over chunks, each chunk a ``lax.fori_loop`` of env steps with a traced
count, until every run meets the stop rule (``still_training``). Not ``lax.scan``: a scan's length is
static, and a run's length is set by its episodes (which end at data-dependent steps) and a stop on a
non-finite loss, so a bounded loop with a traced count serves every chunk size with one compilation.

A *run* is one set of env params and one PRNG key. Runs are a leading array axis: every
function here is written for one run and ``vmap``-ed over runs, so the four rewards x any number of
seeds train in one compiled program, sharded over the local devices along that axis.

``make_train(config, env, env_params) -> train(keys)`` is the whole loop as one jittable function
(PureJaxRL style). ``Trainer`` exposes the same compiled chunk of ``config.chunk_steps`` steps so a
Python driver can run it in pieces with progress, checkpoints and resume (``jaxnav.sac.driver``).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxnav.env import EnvParams, EnvState, NavEnv
from jaxnav.errors import JaxnavError, integer, is_number
from jaxnav.sac import losses
from jaxnav.sac.buffer import (ReplayBuffer, Transition, buffer_add, buffer_add_sample, buffer_init,
                               buffer_sample)
from jaxnav.sac.networks import Actor, TwinCritic, sample_action


class ConfigError(JaxnavError, ValueError):
    """A training configuration that cannot run, with the reason."""


@dataclass(frozen=True)
class SACConfig:
    """Static training configuration: everything here sets a shape or a loop length (Table 5, SPEC 6-7).

    Every field is checked when the config is made: a ConfigError (a JaxnavError) names each that is of the
    wrong type or out of range.
    """

    episodes: int = 1000
    """Episodes per run (SPEC section 7); sizes the per-episode records."""
    max_episode_steps: int = 300
    """Episode maximum step (Table 5), the env's ``max_steps``; bounds the replay capacity."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and the critics (Figures 3, 4)."""
    batch_size: int = 256
    """Minibatch size (Table 5)."""
    buffer_size: int = 1_000_000
    """Replay buffer size (Table 5); capped at episodes x max_episode_steps, which a run never exceeds."""
    chunk_steps: int = 1000
    """The most env steps per compiled chunk between host syncs (the driver may run fewer)."""
    learning_starts: int | None = None
    """Transitions in the buffer before the first update; None: one minibatch."""
    update_schedule: str = "step"
    """``"step"``: one update per env step (MATLAB R2021-22); ``"episode"``: up to ``max_minibatches`` at each
    episode end (MATLAB R2023)."""
    max_minibatches: int = 100
    """Gradient steps at each episode end under the ``"episode"`` schedule (MATLAB's MaxMiniBatchPerEpoch)."""
    demo_batch: int = 0
    """Of each minibatch, transitions drawn from fixed demonstrations (``Trainer(demos=...)``), the rest from the
    run's own buffer, side by side as RLPD samples them (Ball et al. 2023: half and half); 0: none. The own part
    sets when learning starts (``min_fill``) and, under the ``"episode"`` schedule, how many minibatches the
    buffer holds (size // own_batch)."""
    run_group: int = 0
    """Runs vmapped together; groups run one after another (``lax.map``). XLA compiles a vmap's arithmetic per
    batch size, so a run's float results depend on its group's size (never on other runs' data): the same group
    size gives the same bits whatever the number of groups, and so whatever the number of processes the groups
    are split over. 0: all runs in one vmap, no groups."""

    def __post_init__(self):
        # Types first, each by name (a frozen dataclass: the checked values are stored back, so a list of
        # widths becomes the tuple a static argument must be), then the ranges, all problems at once.
        for name, low in (("episodes", 1), ("max_episode_steps", 1), ("batch_size", 1), ("buffer_size", 1),
                          ("chunk_steps", 1), ("max_minibatches", 1), ("demo_batch", 0), ("run_group", 0)):
            value = getattr(self, name)
            if not is_number(value, "iu"):
                raise ConfigError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
            object.__setattr__(self, name, int(value))
        if self.learning_starts is not None:
            object.__setattr__(self, "learning_starts", integer("learning_starts", self.learning_starts,
                                                                error=ConfigError))
        hidden = self.hidden
        if isinstance(hidden, (str, bytes)) or not hasattr(hidden, "__iter__") or not all(
                is_number(w, "iu") for w in hidden):
            raise ConfigError(f"hidden must be a sequence of layer widths (integers), got {hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(w) for w in hidden))
        problems = []
        for name in ("episodes", "max_episode_steps", "batch_size", "buffer_size", "chunk_steps", "max_minibatches"):
            if getattr(self, name) < 1:
                problems.append(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.update_schedule not in ("step", "episode"):
            problems.append(f"update_schedule must be 'step' or 'episode', got {self.update_schedule!r}")
        if not 0 <= self.demo_batch < self.batch_size:
            problems.append(f"demo_batch must be in [0, batch_size - 1] = [0, {self.batch_size - 1}] (the rest of "
                            f"the minibatch is the run's own), got {self.demo_batch}")
        if self.run_group < 0:
            problems.append(f"run_group must be >= 0 (0: all runs in one vmap), got {self.run_group}")
        if not self.hidden or any(w < 1 for w in self.hidden):
            problems.append(f"hidden widths must be positive, got {self.hidden}")
        if not problems and self.own_batch > self.capacity:
            problems.append(f"the minibatch's own part {self.own_batch} (batch_size - demo_batch) is larger than the "
                            f"replay buffer capacity {self.capacity} (= min(buffer_size, episodes x "
                            f"max_episode_steps))")
        if self.learning_starts is not None and not (1 <= self.learning_starts <= self.capacity):
            problems.append(f"learning_starts must be in [1, {self.capacity}], got {self.learning_starts}")
        if problems:
            raise ConfigError("; ".join(problems))

    @property
    def capacity(self) -> int:
        """Replay capacity: min(buffer size, episodes x max steps), since a run never stores more."""
        return min(self.buffer_size, self.episodes * self.max_episode_steps)

    @property
    def own_batch(self) -> int:
        """Transitions per minibatch from the run's own buffer (the rest come from the demonstrations)."""
        return self.batch_size - self.demo_batch

    @property
    def min_fill(self) -> int:
        """Transitions needed before the first gradient step."""
        return self.own_batch if self.learning_starts is None else self.learning_starts


@struct.dataclass
class SACHyperparams:
    """Traced, sweepable scalars (Table 5; MATLAB ``rlSACAgent`` defaults for the entropy weight); each may be
    one number or one per run. ``validate`` checks them against ``HYPER_RANGES``."""

    actor_lr: float = 1e-3
    """Actor learning rate (Table 5), > 0."""
    critic_lr: float = 1e-3
    """Critic learning rate (Table 5), > 0."""
    alpha_lr: float = 3e-4
    """Entropy weight learning rate (MATLAB EntropyWeightOptions), >= 0."""
    gamma: float = 0.99
    """Discount factor (Table 5), in [0, 1]."""
    tau: float = 1e-3
    """Target smooth factor (Table 5), in (0, 1]."""
    initial_alpha: float = 1.0
    """Initial entropy weight (MATLAB's default), > 0."""
    target_entropy: float = -2.0
    """Target entropy (minus the action's dimensions, MATLAB's default)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first value that is not a number in its range (``HYPER_RANGES``)."""
        problem = hyper_problem({name: getattr(self, name) for name in HYPER_RANGES})
        if problem:
            raise ConfigError(problem)


# Where each SAC hyperparameter must lie: (low, high, low included, high included); a value may be one number or
# one per run. The rules are stated with the defaults (Table 5 and MATLAB's), so a refusal says what is allowed.
HYPER_RANGES = {
    "actor_lr": (0.0, math.inf, False, False), "critic_lr": (0.0, math.inf, False, False),
    "alpha_lr": (0.0, math.inf, True, False), "gamma": (0.0, 1.0, True, True), "tau": (0.0, 1.0, False, True),
    "initial_alpha": (0.0, math.inf, False, False), "target_entropy": (-math.inf, math.inf, False, False),
}


def _allowed(low: float, high: float, low_in: bool, high_in: bool) -> str:
    """A range in words: 'in [0, 1]', 'in (0, 1]', '> 0', '>= 0' or 'finite'."""
    if math.isinf(low) and math.isinf(high):
        return "finite"
    if math.isinf(high):
        return f"{'>=' if low_in else '>'} {low:g}"
    return f"in {'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"


def hyper_problem(values: dict, spell=lambda name: name) -> str | None:
    """Why the first of ``values`` (hyperparameter name -> number or per-run numbers) is not allowed, naming it
    as ``spell(name)`` (the command line names them as flags) with its range and default; None if all are."""
    for name, (low, high, low_in, high_in) in HYPER_RANGES.items():
        if name not in values:
            continue
        value = values[name]
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):
            array = np.asarray(None)
        default = SACHyperparams.__dataclass_fields__[name].default
        rule = f"{spell(name)} must be a number {_allowed(low, high, low_in, high_in)} (default {default:g})"
        if isinstance(value, (bool, str, bytes)) or array.dtype.kind not in "iuf":
            return f"{rule}, got {value!r}"
        ok = np.isfinite(array) & ((array >= low) if low_in else (array > low)) & (
            (array <= high) if high_in else (array < high))
        if not bool(np.all(ok)):
            shown = array.item() if array.ndim == 0 else array.tolist()
            return f"{rule}, got {shown}"
    return None


@struct.dataclass
class Learner:
    """Network parameters, target critics, temperature and optimiser states of one run."""

    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState


@struct.dataclass
class EpisodeMetrics:
    """Per-episode record of one run (leading axis: episode index)."""

    episode_return: jax.Array
    steps: jax.Array
    done_reason: jax.Array  # jaxnav.DONE_REASONS index
    final_pose: jax.Array  # (episodes, 3)
    critic_loss: jax.Array  # mean over the episode's updates (NaN when none)
    actor_loss: jax.Array
    alpha_loss: jax.Array
    alpha: jax.Array  # temperature at the episode's end


@struct.dataclass
class EpisodeAccumulator:
    """Sums over the episode in progress."""

    episode_return: jax.Array
    steps: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    alpha_loss: jax.Array
    updates: jax.Array


@struct.dataclass
class RunState:
    """Everything one run carries from step to step."""

    learner: Learner
    buffer: ReplayBuffer
    env_state: EnvState
    obs: jax.Array
    key: jax.Array
    episode: jax.Array  # completed episodes
    current: EpisodeAccumulator
    metrics: EpisodeMetrics
    total_steps: jax.Array
    failed: jax.Array  # a loss went non-finite; the run is frozen from then on
    failed_episode: jax.Array


@struct.dataclass
class UpdateLoop:
    """Carry of the episode-end update loop (``update_schedule="episode"``)."""

    learner: Learner
    loss_sums: jax.Array  # (3,) critic, actor, alpha
    done: jax.Array
    nonfinite: jax.Array
    key: jax.Array


@struct.dataclass
class RunInputs:
    """Per-run constants: the environment parameters (reward weights differ), hyperparameters and the
    demonstrations (None without)."""

    env_params: EnvParams
    hyper: SACHyperparams
    demos: ReplayBuffer | None = None


def still_training(episode, failed, episodes: int):
    """The stop rule, for one run or many (NumPy or JAX arrays): a run trains on while it has episodes left and
    no loss has gone non-finite. The loop, the driver and a multi-process job all stop by it."""
    return (episode < episodes) & ~failed


def _adam(learning_rate):
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


def _zero_accumulator() -> EpisodeAccumulator:
    zero = jnp.zeros((), jnp.float32)
    return EpisodeAccumulator(episode_return=zero, steps=jnp.zeros((), jnp.int32), critic_loss=zero,
                              actor_loss=zero, alpha_loss=zero, updates=jnp.zeros((), jnp.int32))


class Trainer:
    """Builds the per-run step, the compiled chunk and the whole-loop ``train``; see the module docstring."""

    def __init__(self, config: SACConfig, env: NavEnv, env_params: EnvParams,
                 hyper: SACHyperparams | None = None, devices: Sequence[jax.Device] | None = None,
                 demos: ReplayBuffer | None = None):
        self.config = config
        self.env = env
        self.actor = Actor(action_size=env.action_size, hidden=tuple(config.hidden))
        self.critic = TwinCritic(hidden=tuple(config.hidden))
        self.num_runs = _leading_size(env_params.reward_weights, 2)
        if config.run_group and self.num_runs % config.run_group:
            raise ConfigError(f"{self.num_runs} runs do not split into groups of run_group={config.run_group}")
        # One truth for the episode length: the env's, which must be the one the buffer is sized for.
        steps = sorted({int(v) for v in np.asarray(env_params.max_steps).reshape(-1)})
        if steps != [config.max_episode_steps]:
            raise ConfigError(f"the env's max_steps {steps[0] if len(steps) == 1 else steps} differs from "
                              f"SACConfig.max_episode_steps {config.max_episode_steps}, which sizes the replay "
                              f"buffer; set both from one value")
        env_params = env_params.replace(max_steps=jnp.broadcast_to(
            jnp.asarray(env_params.max_steps, jnp.int32), (self.num_runs,)))
        hyper = SACHyperparams() if hyper is None else hyper
        hyper.validate()
        self.inputs = RunInputs(env_params=env_params, hyper=_broadcast_runs(hyper, self.num_runs),
                                demos=_check_demos(demos, config, env, self.num_runs))
        self._sharding = _runs_sharding(self.num_runs, devices)
        if self._sharding is not None:
            self.inputs = jax.device_put(self.inputs, self._sharding)
        shard = {} if self._sharding is None else {"out_shardings": self._sharding}
        self._init = jax.jit(jax.vmap(self._init_run), **shard)
        chunk_shard = {} if self._sharding is None else {
            "in_shardings": (self._sharding, self._sharding, _replicated(self._sharding)),
            "out_shardings": self._sharding}
        self._chunk = jax.jit(self._chunk_impl, donate_argnums=0, **chunk_shard)
        self._compiled = None  # the chunk compiled ahead of time by ``compile``
        self.trace_count = 0  # Python-side traces of the chunk; a test asserts it stays at 1

    # -- one run --------------------------------------------------------------------------------

    def _init_run(self, key: jax.Array, inputs: RunInputs) -> RunState:
        cfg, env = self.config, self.env
        k_actor, k_critic, k_env, key = jax.random.split(key, 4)
        obs, env_state = env.reset(k_env, inputs.env_params)
        actor_params = self.actor.init(k_actor, obs)
        critic_params = self.critic.init(k_critic, obs, jnp.zeros((env.action_size,)))
        log_alpha = jnp.log(jnp.asarray(inputs.hyper.initial_alpha, jnp.float32))
        hyper = inputs.hyper
        learner = Learner(
            actor_params=actor_params, critic_params=critic_params, target_critic_params=critic_params,
            log_alpha=log_alpha, actor_opt=_adam(hyper.actor_lr).init(actor_params),
            critic_opt=_adam(hyper.critic_lr).init(critic_params), alpha_opt=_adam(hyper.alpha_lr).init(log_alpha))
        n = cfg.episodes
        nan = jnp.full((n,), jnp.nan, jnp.float32)
        metrics = EpisodeMetrics(
            episode_return=nan, steps=jnp.zeros((n,), jnp.int32), done_reason=jnp.zeros((n,), jnp.int32),
            final_pose=jnp.full((n, 3), jnp.nan, jnp.float32), critic_loss=nan, actor_loss=nan,
            alpha_loss=nan, alpha=nan)
        return RunState(
            learner=learner, buffer=buffer_init(cfg.capacity, env.observation_size, env.action_size),
            env_state=env_state, obs=obs, key=key, episode=jnp.zeros((), jnp.int32),
            current=_zero_accumulator(), metrics=metrics, total_steps=jnp.zeros((), jnp.int32),
            failed=jnp.zeros((), bool), failed_episode=jnp.full((), -1, jnp.int32))

    def update(self, learner: Learner, batch: Transition, key: jax.Array, hyper: SACHyperparams):
        """One SAC gradient step: critics, then actor, then temperature, then the target critics."""
        k_critic, k_actor = jax.random.split(key)
        (c_loss, _), c_grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(
            learner.critic_params, learner.target_critic_params, learner.actor_params, learner.log_alpha,
            batch, k_critic, hyper.gamma, actor=self.actor, critic=self.critic)
        c_updates, critic_opt = _adam(hyper.critic_lr).update(c_grads, learner.critic_opt)
        critic_params = optax.apply_updates(learner.critic_params, c_updates)

        (a_loss, a_aux), a_grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
            learner.actor_params, critic_params, learner.log_alpha, batch.obs, k_actor,
            actor=self.actor, critic=self.critic)
        a_updates, actor_opt = _adam(hyper.actor_lr).update(a_grads, learner.actor_opt)
        actor_params = optax.apply_updates(learner.actor_params, a_updates)

        t_loss, t_grad = jax.value_and_grad(losses.alpha_loss)(learner.log_alpha, a_aux["log_prob"],
                                                              hyper.target_entropy)
        t_update, alpha_opt = _adam(hyper.alpha_lr).update(t_grad, learner.alpha_opt)
        log_alpha = optax.apply_updates(learner.log_alpha, t_update)

        target = losses.polyak(learner.target_critic_params, critic_params, hyper.tau)
        new = Learner(actor_params=actor_params, critic_params=critic_params, target_critic_params=target,
                      log_alpha=log_alpha, actor_opt=actor_opt, critic_opt=critic_opt, alpha_opt=alpha_opt)
        return new, jnp.stack([c_loss, a_loss, t_loss])

    def _learn_once(self, learner: Learner, batch: Transition, k_update, hyper, learn, select: bool = True):
        """One update on ``batch`` when ``learn``; a non-finite loss keeps the old learner.

        Returns (learner, losses, update count, nonfinite, keep_new). With ``select=False`` the learner
        returned is the updated one and the caller applies ``keep_new`` (outside vmap, where a
        ``lax.cond`` skips the select in the common case that every run keeps its update).
        """
        new_learner, loss_values = self.update(learner, batch, k_update, hyper)
        nonfinite = learn & ~jnp.all(jnp.isfinite(loss_values))
        keep_new = learn & ~nonfinite
        if select:
            new_learner = _select(keep_new, new_learner, learner)
        return new_learner, jnp.where(learn, loss_values, 0.0), learn.astype(jnp.int32), nonfinite, keep_new

    def _learn_many(self, learner: Learner, buffer: ReplayBuffer, key, hyper, count, demos=None):
        """``count`` updates in a while loop (stopping at a non-finite loss); returns summed losses."""
        def cond(loop: UpdateLoop):
            return (loop.done < count) & ~loop.nonfinite

        def body(loop: UpdateLoop):
            key, k_batch, k_update = jax.random.split(loop.key, 3)
            batch = self._with_demos(buffer_sample(buffer, k_batch, self.config.own_batch), demos, k_batch)
            learner, losses_i, _, bad, _ = self._learn_once(loop.learner, batch, k_update, hyper, jnp.asarray(True))
            return UpdateLoop(learner=learner, loss_sums=loop.loss_sums + jnp.where(bad, 0.0, losses_i),
                              done=loop.done + 1, nonfinite=bad, key=key)

        init = UpdateLoop(learner=learner, loss_sums=jnp.zeros(3, jnp.float32), done=jnp.zeros((), jnp.int32),
                          nonfinite=jnp.zeros((), bool), key=key)
        loop = jax.lax.while_loop(cond, body, init)
        return loop.learner, loop.loss_sums, loop.done - loop.nonfinite.astype(jnp.int32), loop.nonfinite

    def _with_demos(self, batch: Transition, demos: ReplayBuffer | None, key) -> Transition:
        """``batch`` followed by ``demo_batch`` demonstrations (their key folded from the batch's, so the run's
        own draws, and without demonstrations its bits, are those of a run without them)."""
        if not self.config.demo_batch:
            return batch
        drawn = buffer_sample(demos, jax.random.fold_in(key, 1), self.config.demo_batch)
        return jax.tree_util.tree_map(lambda own, demo: jnp.concatenate([own, demo]), batch, drawn)

    def _step_run(self, state: RunState, inputs: RunInputs) -> tuple[RunState, jax.Array]:
        """One env step and its learning for one run; returns the new state and whether to keep its learner.

        The returned state holds the *updated* learner; ``_chunk_impl`` reverts it where the flag is False.
        """
        cfg = self.config
        active = still_training(state.episode, state.failed, cfg.episodes)
        key, k_act, k_env, k_batch, k_update = jax.random.split(state.key, 5)

        mean, std = self.actor.apply(state.learner.actor_params, state.obs)
        action, _ = sample_action(mean, std, k_act)
        obs, env_state, reward, terminated, truncated, info = self.env.step(
            k_env, state.env_state, action, inputs.env_params)
        transition = Transition(obs=state.obs, action=action, reward=reward, next_obs=info["final_obs"],
                                terminal=terminated.astype(jnp.float32))
        episode_end = active & (terminated | truncated)
        if cfg.update_schedule == "step":  # MATLAB R2021-R2022: one gradient step per env step
            buffer, batch = buffer_add_sample(state.buffer, transition, active, k_batch, cfg.own_batch)
            batch = self._with_demos(batch, inputs.demos, k_batch)
            learner, loss_sums, updates, nonfinite, keep = self._learn_once(
                state.learner, batch, k_update, inputs.hyper, active & (buffer.size >= cfg.min_fill), select=False)
        else:  # MATLAB R2023: at each episode end, up to max_minibatches gradient steps
            buffer = buffer_add(state.buffer, transition, active)
            filled = buffer.size >= cfg.min_fill
            count = jnp.minimum(cfg.max_minibatches, buffer.size // cfg.own_batch)
            count = jnp.where(episode_end & filled, count, 0)
            learner, loss_sums, updates, nonfinite = self._learn_many(
                state.learner, buffer, k_update, inputs.hyper, count, inputs.demos)
            keep = jnp.asarray(True)

        acc = state.current
        acc = EpisodeAccumulator(
            episode_return=acc.episode_return + reward, steps=acc.steps + 1,
            critic_loss=acc.critic_loss + loss_sums[0], actor_loss=acc.actor_loss + loss_sums[1],
            alpha_loss=acc.alpha_loss + loss_sums[2], updates=acc.updates + updates)
        alpha = jnp.exp(jnp.where(keep, learner.log_alpha, state.learner.log_alpha))
        metrics = _record_episode(state.metrics, state.episode, episode_end, acc, info["final_pose"],
                                  info["done_reason"], alpha)
        acc = jax.tree_util.tree_map(lambda z, a: jnp.where(episode_end, z, a), _zero_accumulator(), acc)

        def frozen(new, old):
            return jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o), new, old)

        new_state = RunState(
            learner=learner, buffer=buffer, env_state=frozen(env_state, state.env_state),
            obs=frozen(obs, state.obs), key=frozen(key, state.key),
            episode=state.episode + episode_end.astype(jnp.int32), current=frozen(acc, state.current),
            metrics=metrics, total_steps=state.total_steps + active.astype(jnp.int32),
            failed=state.failed | nonfinite,
            failed_episode=jnp.where(nonfinite & ~state.failed, state.episode, state.failed_episode))
        return new_state, keep

    # -- all runs -------------------------------------------------------------------------------

    def _chunk_impl(self, states: RunState, inputs: RunInputs, steps: jax.Array) -> RunState:
        self.trace_count += 1
        size = self.config.run_group
        if not size:
            return self._chunk_group(states, inputs, steps)
        # Always through lax.map, one group or many, so a group compiles to the same code either way.
        groups = self.num_runs // size
        split = lambda x: x.reshape((groups, size) + x.shape[1:])  # noqa: E731
        grouped = jax.lax.map(lambda g: self._chunk_group(*g, steps), jax.tree_util.tree_map(split, (states, inputs)))
        return jax.tree_util.tree_map(lambda x: x.reshape((self.num_runs,) + x.shape[2:]), grouped)

    def _chunk_group(self, states: RunState, inputs: RunInputs, steps: jax.Array) -> RunState:
        """``steps`` env steps of every run in one vmapped group."""
        step = jax.vmap(self._step_run)

        def body(_, carry):
            new, keep = step(carry, inputs)
            # Once learning runs, every run keeps its update; skip the select over all parameters then.
            learner = jax.lax.cond(jnp.all(keep), lambda: new.learner,
                                   lambda: _select(keep, new.learner, carry.learner))
            return new.replace(learner=learner)

        # The step count is traced, so the driver sizes every chunk (a bounded time per chunk) with one
        # compilation; a run's steps never depend on where chunks end, so neither do its bits.
        return jax.lax.fori_loop(0, steps, body, states)

    def init(self, keys: jax.Array) -> RunState:
        """Fresh state for every run from one PRNG key per run; refuses, before allocating, what cannot fit."""
        keys = jnp.asarray(keys)
        if keys.shape[0] != self.num_runs:
            raise ConfigError(f"expected {self.num_runs} run keys, got {keys.shape[0]}")
        self.check_memory()
        return self._init(keys, self.inputs)

    def check_memory(self) -> int:
        """Raise ConfigError when the runs' state would not fit in device memory (``check_fits``); return the
        bytes needed."""
        parts = self.memory_parts()
        check_fits(parts, self.num_runs, 1 if self._sharding is None else len(self._sharding.mesh.devices.flat))
        return sum(parts.values())

    @property
    def compiled(self) -> bool:
        """Whether the chunk has been compiled ahead of time (``compile``)."""
        return self._compiled is not None

    def compile(self, states: RunState) -> float:
        """Compile the chunk for ``states``' shapes ahead of time; returns the seconds it took (0 if done)."""
        if self._compiled is not None:
            return 0.0
        tic = time.perf_counter()
        self._compiled = self._chunk.lower(states, self.inputs, self._steps(None)).compile()
        return time.perf_counter() - tic

    def _steps(self, steps: int | None) -> jax.Array:
        """The chunk's traced step count: ``steps`` (default ``config.chunk_steps``), checked."""
        steps = self.config.chunk_steps if steps is None else steps
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ConfigError(f"a chunk takes a positive integer number of steps, got {steps!r}")
        return jnp.asarray(steps, jnp.int32)

    def chunk(self, states: RunState, steps: int | None = None) -> RunState:
        """Advance every run by ``steps`` env steps (default ``config.chunk_steps``; finished runs stay frozen);
        donates ``states``. Any step count runs the one compiled chunk."""
        if self._compiled is not None:
            return self._compiled(states, self.inputs, self._steps(steps))
        return self._chunk(states, self.inputs, self._steps(steps))

    def all_done(self, states: RunState) -> bool:
        """Whether every run has finished its episodes or failed (one host sync)."""
        return not bool(jnp.any(still_training(states.episode, states.failed, self.config.episodes)))

    def train(self, keys: jax.Array) -> RunState:
        """The whole loop on the device: chunks in a ``lax.while_loop`` until every run is done (jittable)."""
        def not_done(states):
            return jnp.any(still_training(states.episode, states.failed, self.config.episodes))

        def body(states):
            return self._chunk_impl(states, self.inputs, self.config.chunk_steps)

        return jax.lax.while_loop(not_done, body, self._init(keys, self.inputs))

    def memory_parts(self) -> dict[str, int]:
        """Device bytes of all runs' training state (what ``init`` allocates) by part: the replay buffers, the
        per-episode records (sized by ``episodes``), and the networks, optimisers and the rest of the carry."""
        shapes = jax.eval_shape(self._init, jax.ShapeDtypeStruct((self.num_runs, 2), jnp.uint32), self.inputs)
        parts = {"replay buffers": tree_bytes(shapes.buffer), "episode records": tree_bytes(shapes.metrics)}
        parts["networks and optimisers"] = tree_bytes(shapes) - sum(parts.values())
        return parts

    def estimate_bytes(self) -> int:
        """Device bytes for all runs' replay buffers, episode records and learner state (what the loop allocates)."""
        return sum(self.memory_parts().values())


def tree_bytes(tree) -> int:
    """Bytes of a pytree of arrays or shape structures."""
    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(tree))


# What shrinks each part of the training state, for a refusal that names the largest.
_SHRINKS = {"replay buffers": "a smaller buffer_size (a run's buffer holds at most episodes x max steps) or fewer "
                              "runs",
            "episode records": "fewer episodes (every episode keeps a record of its return, length, end and losses) "
                               "or fewer runs",
            "networks and optimisers": "fewer runs or narrower hidden layers",
            "env params": "fewer runs (each holds its own copy of the task: map, poses, reward)"}


def check_fits(parts: dict[str, int], runs: int, devices: int = 1) -> None:
    """ConfigError when ``parts`` (bytes over all runs, by name; see ``Trainer.memory_parts``), split over
    ``devices``, exceed the free memory of one (``available_device_bytes``), naming the largest part and what
    shrinks it."""
    needed = sum(parts.values())
    free = available_device_bytes()
    if free is None or needed / devices <= free:
        return
    largest = max(parts, key=parts.get)
    listed = ", ".join(f"{name} {size / 2**30:.2f} GiB" for name, size in sorted(parts.items(), key=lambda kv: -kv[1]))
    raise ConfigError(f"training state needs {needed / 2**30:.2f} GiB for {runs:,} runs ({listed}) but the device has "
                      f"{free / 2**30:.2f} GiB free; the {largest} take the most: use {_SHRINKS.get(largest, 'less')}")


def _select(keep, new, old):
    """``where(keep, new, old)`` leaf by leaf, broadcasting ``keep`` (scalar or (runs,)) over trailing axes."""
    keep = jnp.asarray(keep)

    def pick(n, o):
        return jnp.where(keep.reshape(keep.shape + (1,) * (jnp.ndim(n) - keep.ndim)), n, o)

    return jax.tree_util.tree_map(pick, new, old)


def available_device_bytes(device=None) -> int | None:
    """Memory the device can still allocate (accelerators: allocator limit minus in use; CPU: free RAM)."""
    device = device or jax.local_devices()[0]
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001 - backends without memory stats
        stats = None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _record_episode(metrics: EpisodeMetrics, index, write, acc: EpisodeAccumulator, final_pose, reason, alpha):
    """Write the finished episode's record at ``index`` when ``write``."""
    updates = jnp.maximum(acc.updates, 1).astype(jnp.float32)
    has_updates = acc.updates > 0
    row = EpisodeMetrics(
        episode_return=acc.episode_return, steps=acc.steps, done_reason=reason, final_pose=final_pose,
        critic_loss=jnp.where(has_updates, acc.critic_loss / updates, jnp.nan),
        actor_loss=jnp.where(has_updates, acc.actor_loss / updates, jnp.nan),
        alpha_loss=jnp.where(has_updates, acc.alpha_loss / updates, jnp.nan), alpha=alpha)
    n = metrics.episode_return.shape[0]
    index = jnp.minimum(index, n - 1)

    def put(column, value):
        old = jax.lax.dynamic_index_in_dim(column, index, axis=0, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(column, jnp.where(write, value, old).astype(column.dtype),
                                                   index, axis=0)

    return jax.tree_util.tree_map(put, metrics, row)


def _leading_size(x, expected_ndim: int) -> int:
    x = jnp.asarray(x)
    if x.ndim != expected_ndim:
        raise ConfigError(f"env_params must carry a leading runs axis (reward_weights of shape (runs, terms)); "
                          f"got shape {x.shape}")
    return int(x.shape[0])


def _check_demos(demos: ReplayBuffer | None, config: SACConfig, env: NavEnv, runs: int) -> ReplayBuffer | None:
    """``demos`` if they fit ``config`` and the env (one buffer per run: leading runs axis), else ConfigError:
    demonstrations are given exactly when ``demo_batch`` draws from them."""
    if demos is None:
        if config.demo_batch:
            raise ConfigError(f"demo_batch={config.demo_batch} draws from demonstrations, but none were given")
        return None
    if not config.demo_batch:
        raise ConfigError("demonstrations were given but demo_batch is 0, so no minibatch would draw from them")
    if not isinstance(demos, ReplayBuffer):
        raise ConfigError(f"demos must be a ReplayBuffer (jaxnav.sac.buffer_from), got {type(demos).__name__}")
    shapes = {"obs": (env.observation_size,), "action": (env.action_size,), "reward": (), "next_obs":
              (env.observation_size,), "terminal": ()}
    for name, tail in shapes.items():
        shape = tuple(np.shape(getattr(demos.data, name)))
        if len(shape) != 2 + len(tail) or shape[0] != runs or shape[2:] != tail:
            raise ConfigError(f"demos.data.{name} must have shape (runs={runs}, capacity) + {tail}, got {shape}")
    if np.shape(demos.size) != (runs,) or int(np.min(demos.size)) < 1:
        raise ConfigError(f"demos must hold at least one transition for each of the {runs} runs")
    return demos


def _broadcast_runs(tree, runs: int):
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (runs,) + jnp.shape(x))
        if jnp.ndim(x) == 0 else jnp.asarray(x, jnp.float32), tree)


def sharded_devices(num_runs: int, devices=None) -> int:
    """How many local devices (or of ``devices``) the runs are sharded over: the most that divide the run count."""
    count = len(jax.local_devices() if devices is None else devices)
    return max(d for d in range(1, count + 1) if num_runs % d == 0)


def _runs_sharding(num_runs: int, devices):
    """A 1-D mesh over the largest number of local devices that divides the run count (None for one)."""
    devices = list(jax.local_devices() if devices is None else devices)
    usable = sharded_devices(num_runs, devices)
    if usable == 1:
        return None
    mesh = jax.sharding.Mesh(np.asarray(devices[:usable]), ("runs",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs"))


def _replicated(sharding: jax.sharding.NamedSharding) -> jax.sharding.NamedSharding:
    """The same mesh, every device holding the whole value (the chunk's step count)."""
    return jax.sharding.NamedSharding(sharding.mesh, jax.sharding.PartitionSpec())


def make_train(config: SACConfig, env: NavEnv, env_params: EnvParams, hyper: SACHyperparams | None = None):
    """PureJaxRL-style constructor: returns ``train(keys) -> RunState``, the whole loop as one function."""
    return Trainer(config, env, env_params, hyper).train


__all__ = ["SACConfig", "SACHyperparams", "HYPER_RANGES", "hyper_problem", "Trainer", "RunState", "EpisodeMetrics",
           "make_train", "ConfigError", "check_fits", "tree_bytes", "available_device_bytes", "sharded_devices",
           "Learner", "EpisodeAccumulator", "UpdateLoop", "RunInputs", "still_training"]
