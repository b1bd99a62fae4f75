"""Training callbacks."""

from __future__ import annotations

import os
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["AtomicCheckpointCallback", "latest_checkpoint"]


class AtomicCheckpointCallback(BaseCallback):
    """Like SB3's CheckpointCallback (same file names, VecNormalize statistics included),
    but each file is written to a temporary name and renamed into place, so a run killed
    mid-save never leaves a truncated checkpoint behind."""

    def __init__(self, save_freq: int, save_path, name_prefix: str = "ckpt", verbose: int = 0):
        super().__init__(verbose)
        self.save_freq, self.save_path, self.name_prefix = save_freq, Path(save_path), name_prefix

    def _init_callback(self) -> None:
        self.save_path.mkdir(parents=True, exist_ok=True)

    def _write(self, final: Path, write) -> None:
        tmp = final.with_name(f".{final.name}.tmp{os.getpid()}")
        write(tmp)
        os.replace(tmp, final)

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            steps = self.num_timesteps
            model_path = self.save_path / f"{self.name_prefix}_{steps}_steps.zip"
            vn = self.model.get_vec_normalize_env()
            if vn is not None:  # statistics first: a checkpoint zip always has its pair
                self._write(self.save_path / f"{self.name_prefix}_vecnormalize_{steps}_steps.pkl",
                            vn.save)
            def save(p):
                with open(p, "wb") as f:
                    self.model.save(f)
            self._write(model_path, save)
        return True


def latest_checkpoint(directory) -> Path:
    """The newest checkpoint zip in ``directory`` (or its ``checkpoints/``) that has its
    VecNormalize statistics beside it."""
    d = Path(directory)
    if (d / "checkpoints").is_dir():
        d = d / "checkpoints"
    best = None
    for z in d.glob("*_steps.zip"):
        prefix, _, rest = z.name.rpartition("_")
        head, _, steps = prefix.rpartition("_")
        if not steps.isdigit() or not (d / f"{head}_vecnormalize_{steps}_steps.pkl").exists():
            continue
        if best is None or int(steps) > best[0]:
            best = (int(steps), z)
    if best is None:
        raise FileNotFoundError(f"no complete checkpoint (zip + VecNormalize pair) in {d}")
    return best[1]
