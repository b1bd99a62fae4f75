"""Start a training run from a trained policy of another task (``train.py --init-from``).

The new model's weights are the source's wherever the shapes agree. The first layers, whose
inputs are the observations, are matched by observation name: a column of an observation
the source saw is the source's column, a new observation's column starts at zero, so the
warm-started policy acts at first exactly as the source does on the observations they
share, and learns what the new ones are for. The observation statistics of VecNormalize
follow the same map (new observations start at mean 0, variance 1, with a small count so
that their statistics are learned in the first rollouts); the return statistics start
afresh, since the rewards differ. A fine-tune on the source's own task (``same_task``)
keeps all of the source's statistics, their counts included, as ``--resume`` would.

Observation names: ``cpa_gym.envs.OBS_NAMES`` (the balance tasks, 8 or 9 numbers) and
``PathConfig.obs_names`` (the path task), where the heading error to the course tangent
takes the place of the heading error to the command (``RENAMED``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..policies.algos import MIRROR_POLICY
from ..policies.mirror import MirrorActorCriticPolicy

__all__ = ["RENAMED", "column_map", "init_from"]

#: Observation of the new task -> the source task's observation with the same meaning.
RENAMED = {"course_heading_error": "heading_error"}
#: Count given to the warm-started observation statistics: about 25 rollouts of 16 x 256
#: steps, so the new observations' statistics settle early and the shared ones barely move.
WARM_COUNT = 1e5


def column_map(new_names, source_names) -> list[int | None]:
    """For each new observation, the index of the source observation it is (or None)."""
    src = {n: i for i, n in enumerate(source_names)}
    return [src.get(RENAMED.get(n, n), src.get(n)) for n in new_names]


def _is_mirror(policy) -> bool:

    return isinstance(policy, MirrorActorCriticPolicy)


def init_from(model, venv, source: Path, new_names, source_names, same_task: bool = False) -> dict:
    """Copy the safe-format policy in ``source`` (``policy.npz``, ``normalize.npz``) into
    ``model`` (an SB3 model, built, not trained) and the VecNormalize ``venv``. Returns a
    summary (what was copied) for the run's meta.json.

    ``same_task``: the source was trained on the new run's task (the same env id), so its
    rewards are the new run's and its return statistics are copied too. Otherwise they start
    afresh; for a fine-tune that would rescale the rewards the critic was trained on, and
    the first updates undo much of what the policy knew."""
    source = Path(source)
    spec = json.loads((source / "policy.json").read_text())
    weights = dict(np.load(source / "policy.npz"))
    cols = column_map(new_names, source_names)
    _check_source(source, spec, model, source_names)
    state, copied, widened = _mapped_state(model, weights, source, cols, len(source_names))
    model.policy.load_state_dict(state)
    returns = _copy_statistics(venv, np.load(source / "normalize.npz"), cols, same_task)
    return {
        "source": str(source),
        "copied": copied,
        "widened": widened,
        "new_observations": [n for n, i in zip(new_names, cols, strict=False) if i is None],
        "return_statistics": returns,
    }


def _check_source(source: Path, spec: dict, model, source_names) -> None:
    """Refuse a source that does not observe its task's numbers, or is a mirror policy
    loaded into a plain one."""
    if len(source_names) != spec["observation_space"]["shape"][0]:
        raise ValueError(
            f"--init-from {source}: the policy observes "
            f"{spec['observation_space']['shape'][0]} numbers, not the "
            f"{len(source_names)} of its task"
        )
    if spec.get("policy_class") == MIRROR_POLICY and not _is_mirror(model.policy):
        # The tensors would load, but without the mirror average they act differently.
        raise ValueError(
            f"--init-from {source}: the policy is a {MIRROR_POLICY}; train one "
            f'too (--hyperparams \'{{"policy": "{MIRROR_POLICY}"}}\'), or '
            f"start from the plain MlpPolicy it was symmetrized from "
            f"(its meta.json, symmetrized_from)"
        )


def _mapped_state(model, weights: dict, source: Path, cols, n_source: int):
    """(the model's state dict with the source's ``weights``, the keys copied as they are, the
    first layers' keys, widened by the observation map ``cols``)."""
    import torch

    state = model.policy.state_dict()
    n_new = len(cols)
    copied, widened = [], []
    for k, target in state.items():
        if k not in weights:
            raise ValueError(
                f"--init-from {source}: the policy has no {k!r}; is it of the "
                f"same algorithm and architecture?"
            )
        w = torch.as_tensor(weights[k], dtype=target.dtype)
        first = (
            target.ndim == 2
            and target.shape[1] == n_new
            and w.ndim == 2
            and w.shape == (target.shape[0], n_source)
        )
        if first and cols != list(range(n_new)):
            wide = torch.zeros_like(target)
            for j, i in enumerate(cols):
                if i is not None:
                    wide[:, j] = w[:, i]
            state[k] = wide
            widened.append(k)
        elif w.shape == target.shape:
            state[k] = w
            copied.append(k)
        else:
            raise ValueError(
                f"--init-from {source}: {k} has shape {tuple(w.shape)}, the new "
                f"model {tuple(target.shape)}: not the same architecture"
            )
    return state, copied, widened


def _copy_statistics(venv, norm, cols, same_task: bool) -> str:
    """The source's observation statistics into ``venv`` by ``cols`` (new observations at
    mean 0, variance 1), at ``WARM_COUNT``; if ``same_task``, at the source's own count (unless
    there are new observations), and its return statistics too. Returns "copied" or "fresh"
    (the return statistics).

    A fine-tune keeps the source's count because the statistics are the policy's input
    scaling: restarted at ``WARM_COUNT`` they follow the fine-tune's first few hundred
    thousand steps, and a fine-tune with another speed draw then feeds the copied network
    inputs shifted by about one standard deviation (the path policy's speeds, under a
    uniform draw), which it has not learnt to read."""
    mean, var = np.zeros(len(cols)), np.ones(len(cols))
    for j, i in enumerate(cols):
        if i is not None:
            mean[j], var[j] = norm["obs_mean"][i], norm["obs_var"][i]
    # A fine-tune that adds observations (the controller's memory, envs.memory) restarts the
    # count too: at the source's count the new ones' statistics would stay at (0, 1).
    grown = any(i is None for i in cols)
    count = float(norm["obs_count"]) if same_task and not grown else WARM_COUNT
    venv.obs_rms.mean, venv.obs_rms.var, venv.obs_rms.count = mean, var, count
    if not (same_task and bool(norm["norm_reward"]) and venv.norm_reward):
        return "fresh"
    ret = venv.ret_rms
    ret.mean, ret.var, ret.count = (
        float(norm["ret_mean"]),
        float(norm["ret_var"]),
        float(norm["ret_count"]),
    )
    return "copied"
