"""Per-run episode scalars in TensorBoard's format, written in ``tb/`` as episodes finish (tensorboardX)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxnav.experiment.runs import RunSpec


class TensorBoardLogger:
    """Per-run episode scalars to ``tb/`` (tensorboardX), written as episodes finish."""

    def __init__(self, log_dir: Path, spec: RunSpec, already=None):
        try:
            from tensorboardX import SummaryWriter  # an optional extra (jaxnav[experiment]), needed only here
        except ImportError:  # the core install trains without it: metrics.csv holds every episode
            print("jaxnav: no TensorBoard logs (they need tensorboardX: pip install 'jaxnav[experiment]'); "
                  "metrics.csv holds every episode", flush=True)
            SummaryWriter = None
        self.writer = None if SummaryWriter is None else SummaryWriter(str(log_dir))
        self.spec = spec
        # Episodes a resumed run logged before its checkpoint are not logged again.
        self.written = np.zeros(len(spec), dtype=np.int64) if already is None else np.asarray(already, np.int64)

    def log(self, states, _chunk: int) -> None:
        """Write every episode finished since the last call."""
        done = np.asarray(states.episode)
        if self.writer is None or (done <= self.written).all():
            return
        m = jax.device_get(states.metrics)
        for i, (reward, seed) in enumerate(self.spec.labels):
            for ep in range(int(self.written[i]), int(min(done[i], m.steps.shape[1]))):
                tag = f"{reward}/seed{seed}"
                self.writer.add_scalar(f"{tag}/return", float(m.episode_return[i, ep]), ep + 1)
                self.writer.add_scalar(f"{tag}/steps", int(m.steps[i, ep]), ep + 1)
                self.writer.add_scalar(f"{tag}/alpha", float(m.alpha[i, ep]), ep + 1)
                if np.isfinite(m.critic_loss[i, ep]):
                    self.writer.add_scalar(f"{tag}/critic_loss", float(m.critic_loss[i, ep]), ep + 1)
                    self.writer.add_scalar(f"{tag}/actor_loss", float(m.actor_loss[i, ep]), ep + 1)
            self.written[i] = max(self.written[i], int(done[i]))
        self.writer.flush()

    def close(self) -> None:
        """Flush and close."""
        if self.writer is not None:
            self.writer.close()


__all__ = ["TensorBoardLogger"]
