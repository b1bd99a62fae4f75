"""``predict`` in Stable-Baselines3's convention for every policy of agents/, on top of the
batch-in, batch-out ``act`` that evaluation uses.

SB3's ``model.predict(observation, state=None, episode_start=None, deterministic=False)``
takes one observation or a batch and returns ``(action, state)``; code written for an SB3
model therefore runs unchanged on a loaded policy or a baseline. One difference: here
``deterministic`` defaults to True (the policies are evaluated deterministically, and the
baselines have no noise to add); ``deterministic=False`` samples a trained policy's action
distribution, as SB3 does.
"""

from __future__ import annotations

import contextlib
import sys

import numpy as np

__all__ = ["SB3Predict", "one_torch_thread"]


class SB3Predict:
    """Mixin: ``predict`` (SB3's convention) from ``act(obs_batch, episode_start=None,
    deterministic=True)``."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """(action, state): one observation in, one action out, or a batch for a batch.
        ``state`` is passed through (these policies keep no recurrent state for the
        caller); ``episode_start`` marks rows whose episode has just begun."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        start = None
        if episode_start is not None:
            start = np.asarray(episode_start, bool).reshape(-1)
            if start.shape[0] != batch.shape[0]:
                raise ValueError(
                    f"episode_start must have one flag per observation "
                    f"({batch.shape[0]}), got {start.shape[0]}"
                )
        act = self.act(batch, episode_start=start, deterministic=deterministic)
        return (act[0] if single else act), state


@contextlib.contextmanager
def one_torch_thread():
    """Run a policy's forward pass on one torch thread: a network of this size, on one row or
    a few hundred, is 25-100x faster on one thread than on two busy cores (thread hand-offs
    dominate), training uses one thread too, and the actions then do not depend on the core
    count (a matrix product's last bits depend on how it is split between threads)."""
    torch = sys.modules.get("torch")  # only if a policy brought it in
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
