"""Convert a trained SB3 policy into the safe format: files that cannot run code.

    python -m cpa_gym_agents export runs/ppo-seed0            # writes policy.json, policy.npz and
                                                      # normalize.npz beside its model.zip
    python -m cpa_gym_agents export runs/ppo-seed0 --out agents/pretrained/mine   # + its meta.json
    python -m cpa_gym_agents export runs/ppo-seed0/eval/best_model.zip --out runs/ppo-seed0-best

SB3's ``model.zip`` and ``vecnormalize.pkl`` are pickles: loading one runs whatever code it
holds, so ``load_policy`` refuses them unless ``trust_pickle=True``. The export reads them
once (so convert only files you trust, e.g. your own runs) and writes what ``load_policy``
reads without unpickling (the names are ``cpa_gym_agents.rundir``'s):

* ``policy.json``: the algorithm, SB3's policy class (``MlpPolicy``) and the keywords that
  rebuild it (net_arch, activation function by name, log_std_init, ...; SB3's own
  ``_get_constructor_parameters``, the ones ``BasePolicy.save`` pickles), the observation
  and action spaces as plain numbers, where it came from (file names and SHA-256) and the
  versions that wrote it;
* ``policy.npz``: the network's ``state_dict``, one float32 array per tensor;
* ``normalize.npz``: the VecNormalize statistics and settings (observation mean, variance
  and count, return statistics, ``clip_obs``, ``epsilon``, whether observations and rewards
  were normalised), float64 as VecNormalize keeps them.

PPO, SAC and TD3 ``MlpPolicy`` networks export; anything else (another policy class or
features extractor, a keyword JSON cannot hold) is refused with the reason. Every export is
checked before it is kept: on ``--check`` observations (half uniform within the observation
space, half about the training mean) the loaded export must act as the SB3 model does
through ``load_policy(..., trust_pickle=True)``, to ``TOLERANCE``; it has always matched bit
for bit, and the largest difference is recorded in policy.json. train.py exports every run
it finishes (and ``--export DIR`` writes a copy elsewhere, e.g. to ship it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
from gymnasium import spaces

from cpa_gym.checks import is_integer

from .. import rundir
from ..provenance import policy_versions
from .algos import ALGOS, MIRROR_POLICY, algo_class
from .loading import SB3Policy, _load_pickled, load_policy
from .safe_format import (
    ACTIVATIONS,
    FORMAT,
    FORMAT_VERSION,
    POLICY_CLASS,
    normalize_arrays,
    policy_class_name,
    sha256_of,
    space_to_json,
)

__all__ = [
    "export_policy",
    "write_npz",
    "write_json",
    "policy_spec",
    "check_observations",
    "max_action_difference",
    "TOLERANCE",
    "main",
]

#: The largest |action difference| an export may have from its SB3 model.
TOLERANCE = 1e-6
# Constructor keywords that do not change what the policy computes: not exported.
_NOT_EXPORTED = (
    "observation_space",
    "action_space",
    "lr_schedule",
    "optimizer_class",
    "optimizer_kwargs",
)


def _plain(v, key: str):
    """``v`` as plain JSON (None, bool, int, finite float, str, lists, objects), else a
    ValueError naming the keyword."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            raise ValueError(f"policy keyword {key}={v!r} is not a finite number")
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x, key) for x in v]
    if isinstance(v, dict) and all(isinstance(k, str) for k in v):
        return {k: _plain(x, f"{key}.{k}") for k, x in v.items()}
    raise ValueError(
        f"policy keyword {key}={v!r} cannot be written as JSON: only plain "
        f"numbers, strings, lists and objects can be exported"
    )


def _algo_of(model) -> str:
    for algo in ALGOS:
        if isinstance(model, algo_class(algo)):
            return algo
    raise ValueError(f"{type(model).__name__} is not one of {', '.join(ALGOS.values())}")


def policy_spec(model) -> dict:
    """policy.json's description of the SB3 algorithm ``model``'s network (without its
    source, versions and check, which ``export_policy`` adds)."""
    import torch.nn as nn
    from stable_baselines3.common.torch_layers import FlattenExtractor

    algo = _algo_of(model)
    cls = type(model.policy)
    class_name = policy_class_name(algo, cls)
    if class_name is None:
        raise ValueError(
            f"only {ALGOS[algo]}'s {POLICY_CLASS} (or PPO's {MIRROR_POLICY}) can "
            f"be exported; this model's policy is {cls.__module__}.{cls.__name__}"
        )
    kw = {}
    for k, v in model.policy._get_constructor_parameters().items():
        if k in _NOT_EXPORTED:
            continue
        if k == "activation_fn":
            name = getattr(v, "__name__", None)
            if name not in ACTIVATIONS or getattr(nn, name) is not v:
                raise ValueError(
                    f"activation_fn {v!r} is not one of torch.nn's {', '.join(ACTIVATIONS)}"
                )
            kw[k] = name
        elif k == "features_extractor_class":
            if v is not FlattenExtractor:
                raise ValueError(
                    f"features_extractor_class {v!r}: only SB3's FlattenExtractor can be exported"
                )
            kw[k] = "FlattenExtractor"
        else:
            kw[k] = _plain(v, k)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algo": algo,
        "policy_class": class_name,
        "policy_kwargs": kw,
        "observation_space": space_to_json(model.policy.observation_space),
        "action_space": space_to_json(model.policy.action_space),
    }


def _frame_space(policy: SB3Policy):
    """The observation space of one step (the model's may be k stacked ones)."""
    vn = policy.vec_normalize
    if vn is not None:
        return vn.observation_space
    space, k = policy.model.observation_space, policy.frame_stack
    # VecFrameStack's stacked bounds repeat each entry k times (np.repeat).
    return spaces.Box(low=space.low[::k], high=space.high[::k], dtype=np.float32)


def check_observations(policy: SB3Policy, n: int, seed: int = 0) -> np.ndarray:
    """``n`` observations of one step for ``policy``: half uniform within its observation
    space (where a bound is infinite, 10 standard deviations of the training statistics),
    half the training mean plus its standard deviation times a standard normal."""
    rng = np.random.default_rng(seed)
    space = _frame_space(policy)
    vn = policy.vec_normalize
    rms = getattr(vn, "obs_rms", None) if vn is not None and vn.norm_obs else None
    mean = np.zeros(space.shape) if rms is None else np.asarray(rms.mean, np.float64)
    std = np.ones(space.shape) if rms is None else np.sqrt(np.asarray(rms.var, np.float64))
    lo = np.where(np.isfinite(space.low), space.low, mean - 10 * std)
    hi = np.where(np.isfinite(space.high), space.high, mean + 10 * std)
    half = n // 2
    uniform = rng.uniform(lo, hi, size=(half, *space.shape))
    near = mean + std * rng.standard_normal((n - half, *space.shape))
    return np.concatenate([uniform, near]).astype(np.float32)


def max_action_difference(
    a: SB3Policy, b: SB3Policy, obs: np.ndarray, rows: int = 50, seed: int = 0
) -> float:
    """Largest |a - b| over the actions of ``obs`` fed ``rows`` at a time in order (so a
    frame-stacking policy's history fills and is cleared at random episode starts)."""
    rng = np.random.default_rng(seed)
    a.reset(rows)
    b.reset(rows)
    worst = 0.0
    n = len(obs) // rows * rows
    blocks = [obs[i : i + rows] for i in range(0, n, rows)] + ([obs[n:]] if n < len(obs) else [])
    for i, x in enumerate(blocks):
        start = None if i == 0 or len(x) != rows else rng.random(rows) < 0.1
        worst = max(worst, float(np.max(np.abs(a.act(x, start) - b.act(x, start)))))
    return worst


def write_npz(path: Path, arrays: dict) -> None:
    """Write (atomically) ``arrays`` as an uncompressed .npz at ``path``."""

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: numpy adds no ".npz" to the name
            np.savez(f, **arrays)

    rundir.atomic_write(path, write)


def write_json(path: Path, data: dict) -> None:
    """Write (atomically) ``data`` as indented JSON (no NaN) at ``path``."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    rundir.atomic_write(path, lambda p: p.write_text(text))


def export_policy(
    source, out=None, *, normalize: bool = True, check: int = 2000, seed: int = 0
) -> dict:
    """Write the safe format of the SB3 policy ``source`` (a run directory, whose
    ``model.zip`` is exported, or a model file) into ``out`` (default: the run directory;
    required for a model file other than a run's ``model.zip``), with the run's meta.json
    when ``out`` is elsewhere. ``source`` is unpickled: only export files you trust.

    ``normalize=False`` exports a model without statistics (then ``load_policy`` needs
    ``normalize=False`` too). Returns {"out", "files", "observations", "max_abs_difference"};
    raises ValueError (and keeps nothing of it) if the export acts differently from the SB3
    model by more than ``TOLERANCE`` on ``check`` observations."""
    model_path, out = _export_paths(source, out, check)
    sb3 = _load_pickled(model_path, None, "cpu", normalize)
    spec = policy_spec(sb3.model)
    weights = {k: v.detach().cpu().numpy() for k, v in sb3.model.policy.state_dict().items()}
    norm = None if sb3.vec_normalize is None else normalize_arrays(sb3.vec_normalize)
    stats_path = rundir.stats_for(model_path)
    same = out.resolve() == model_path.parent.resolve()
    spec["source"] = {
        "model": model_path.name if same else str(model_path),
        "model_sha256": sha256_of(model_path),
        "stats": None if norm is None else (stats_path.name if same else str(stats_path)),
        "stats_sha256": None if norm is None else sha256_of(stats_path),
    }
    spec["versions"] = policy_versions()
    spec_path = _write_export(out, model_path, spec, weights, norm)

    diff = 0.0
    if check:
        diff = _check_export(sb3, out, spec_path, model_path, normalize, check, seed)
        spec["check"] = {
            "observations": check,
            "seed": seed,
            "max_abs_difference": diff,
            "tolerance": TOLERANCE,
        }
        write_json(spec_path, spec)
    files = [spec_path, out / rundir.POLICY_WEIGHTS] + ([out / rundir.NORMALIZE] if norm else [])
    if (out / rundir.META).is_file():
        files.append(out / rundir.META)
    return {"out": out, "files": files, "observations": check, "max_abs_difference": diff}


def _export_paths(source, out, check) -> tuple[Path, Path]:
    """(the model file to export, the directory to write), checked."""
    src = Path(source)
    if src.is_dir():
        model_path = src / rundir.MODEL
        if not model_path.is_file():
            raise FileNotFoundError(f"{src} has no {rundir.MODEL} to export")
    else:
        model_path = rundir.model_file(src)
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"{model_path} is not an SB3 model file (not a zip archive)")
    if out is None:
        if model_path.name != rundir.MODEL:
            raise ValueError(
                f"{model_path} is not a run's final {rundir.MODEL}: say where its "
                f"export goes (--out DIR)"
            )
        out = model_path.parent
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a directory")
    if not is_integer(check) or check < 0:
        raise ValueError(f"check must be a non-negative int, got {check!r}")
    return model_path, out


def _write_export(out: Path, model_path: Path, spec: dict, weights: dict, norm) -> Path:
    """Write the export's files into ``out`` (policy.json last); returns policy.json's path."""
    out.mkdir(parents=True, exist_ok=True)
    spec_path = out / rundir.POLICY_JSON
    if spec_path.exists():
        spec_path.unlink()  # until the new export is complete and checked, none is there
    write_npz(out / rundir.POLICY_WEIGHTS, weights)
    if norm is not None:
        write_npz(out / rundir.NORMALIZE, norm)
    elif (out / rundir.NORMALIZE).exists():
        (out / rundir.NORMALIZE).unlink()  # an earlier export's: not this policy's
    run_meta = rundir.run_dir_of(model_path) / rundir.META
    if run_meta.is_file() and run_meta.resolve() != (out / rundir.META).resolve():
        rundir.atomic_write(out / rundir.META, lambda p: shutil.copyfile(run_meta, p))
    write_json(spec_path, spec)
    return spec_path


def _check_export(sb3, out, spec_path, model_path, normalize, check, seed) -> float:
    """The largest action difference of the export from the SB3 model on ``check``
    observations; policy.json is removed if it is too large or the check fails."""
    try:
        safe = load_policy(out, normalize=normalize)
        diff = max_action_difference(sb3, safe, check_observations(sb3, check, seed))
    except Exception:
        spec_path.unlink()
        raise
    if not diff <= TOLERANCE:
        spec_path.unlink()
        raise ValueError(
            f"the export of {model_path} acts differently from the SB3 model "
            f"(largest action difference {diff:.3g} > {TOLERANCE:g} on {check} "
            f"observations): not written"
        )
    return diff


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents export", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument(
        "source",
        type=Path,
        help="run directory (its model.zip) or SB3 model file to convert; it is "
        "unpickled, so convert only files you trust",
    )
    ap.add_argument(
        "--out",
        type=Path,
        help="directory to write into (default: beside the run's model.zip; "
        "needed for a checkpoint or best model)",
    )
    ap.add_argument(
        "--no-normalize",
        action="store_true",
        help="export a model that has no VecNormalize statistics",
    )
    ap.add_argument(
        "--check",
        type=int,
        default=2000,
        metavar="N",
        help="observations on which the export must act as the SB3 model "
        "(default 2000; 0 skips the check)",
    )
    a = ap.parse_args(argv)
    if a.check < 0:
        ap.error(f"--check must be >= 0, got {a.check}")
    try:
        r = export_policy(a.source, a.out, normalize=not a.no_normalize, check=a.check)
    except (OSError, ValueError, TypeError) as e:
        from ..cli import one_line

        ap.error(one_line(e) or type(e).__name__)
    print(f"wrote {', '.join(str(f) for f in r['files'])}")
    if a.check:
        print(
            f"checked: on {r['observations']} observations its actions equal the SB3 "
            f"model's (largest difference {r['max_abs_difference']:.3g})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
