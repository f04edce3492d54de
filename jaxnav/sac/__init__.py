"""Soft Actor-Critic on the device (SPEC section 6), split like brax: networks, losses, buffer, train."""

from jaxnav.sac.buffer import ReplayBuffer, Transition, buffer_add, buffer_from, buffer_init, buffer_sample
from jaxnav.sac.networks import Actor, TwinCritic, deterministic_action, log_prob_tanh_gaussian, sample_action
from jaxnav.sac.train import ConfigError, EpisodeMetrics, RunState, SACConfig, SACHyperparams, Trainer, make_train

__all__ = ["Actor", "TwinCritic", "ReplayBuffer", "Transition", "buffer_add", "buffer_from", "buffer_init",
           "buffer_sample", "deterministic_action", "log_prob_tanh_gaussian", "sample_action", "ConfigError",
           "EpisodeMetrics", "RunState", "SACConfig", "SACHyperparams", "Trainer", "make_train"]
