"""Training callbacks that save models together with their VecNormalize statistics, each
file written atomically (``rundir.atomic_write``), under the names of ``cpa_gym_agents.rundir``."""

from __future__ import annotations

from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from .. import rundir

__all__ = ["AtomicCheckpointCallback", "SaveBestWithStatistics", "save_model_and_stats"]


def _save_model(model, path: Path) -> None:
    with open(path, "wb") as f:  # a file object: SB3 writes it as is, no suffix games
        model.save(f)


def save_model_and_stats(model, model_path: Path) -> None:
    """Write ``model`` and its training env's VecNormalize to ``model_path`` and
    ``rundir.stats_for(model_path)``. Statistics first: a model file under its real name
    always has its pair (what ``latest_checkpoint`` relies on after a kill)."""
    vn = model.get_vec_normalize_env()
    if vn is not None:
        rundir.atomic_write(rundir.stats_for(model_path), vn.save)
    rundir.atomic_write(model_path, lambda p: _save_model(model, p))


class AtomicCheckpointCallback(BaseCallback):
    """Like SB3's CheckpointCallback (same file names, VecNormalize statistics included),
    but atomic, so a run killed mid-save never leaves a truncated checkpoint behind."""

    def __init__(self, save_freq: int, run_dir, verbose: int = 0):
        super().__init__(verbose)
        self.save_freq, self.run_dir = save_freq, Path(run_dir)

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            save_model_and_stats(
                self.model, rundir.checkpoint_model(self.run_dir, self.num_timesteps)
            )
        return True


class SaveBestWithStatistics(BaseCallback):
    """``EvalCallback(callback_on_new_best=...)``: saves the new best model with its
    statistics as ``eval/best_model.zip`` + ``eval/best_model_vecnormalize.pkl`` (use it
    with ``best_model_save_path=None``, so SB3 does not write a model without them)."""

    def __init__(self, run_dir, verbose: int = 0):
        super().__init__(verbose)
        self.run_dir = Path(run_dir)

    def _on_step(self) -> bool:
        save_model_and_stats(self.model, rundir.best_model(self.run_dir))
        return True
