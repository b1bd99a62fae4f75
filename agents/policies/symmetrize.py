"""The left-right symmetric version of a trained PPO policy, made without training.

    python -m cpa_gym_agents symmetrize SOURCE --out DEST

``SOURCE`` is a policy in the safe format (``policy.json``, ``policy.npz``, ``normalize.npz``,
``meta.json``: a shipped policy, or a run after ``cpa_gym_agents.policies.export``) whose network is
SB3's ``MlpPolicy``. ``DEST`` gets the same network as
``cpa_gym_agents.policies.mirror.MirrorMlpPolicy``, which averages the action mean (and the value)
over each observation and its mirror image, and the same statistics made symmetric the way
``MirrorRunningMeanStd`` would have counted them: each odd observation's mean becomes 0 and its
variance the mean square, var + mean^2 (the moments of the data together with its mirror image); the
even ones are unchanged.

Why: the bicycle and every task are symmetric about the bicycle's plane, so the best policy is odd
in the mirrored observations for the steer torque. An MLP trained by PPO is not; its standing steer
torque from the straight, upright state is what the heading loop has to hold off
(``cpa_gym_agents.policies.mirror``). Averaging removes it and keeps what the policy learned on both
sides.

The result is checked before it is kept, on ``--check`` observations (those
``cpa_gym_agents.policies.export`` checks on): its actions equal the clipped average of the source
network's action means over each normalised observation and its mirror image (the source
network loaded on its own, the normalisation, average and clipping done here in NumPy;
``TOLERANCE``), and mirroring an observation mirrors the action. If not, ``policy.json`` is
removed, so nothing loadable is left. ``meta.json`` is the source's, with a
``symmetrized_from`` record (the command, the source and its files' SHA-256).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from .. import rundir
from ..provenance import policy_versions
from ..tasks import make_env, obs_names_of
from .algos import MIRROR_POLICY
from .export import check_observations, write_json, write_npz
from .loading import load_policy
from .mirror import ACTION_SIGNS, obs_signs
from .safe_format import FORMAT, POLICY_CLASS, sha256_of

__all__ = ["TOLERANCE", "symmetric_statistics", "symmetrize", "main"]

#: Largest action difference the check allows (float32 matrix products of two shapes).
TOLERANCE = 1e-6


def symmetric_statistics(norm: dict, signs) -> dict:
    """normalize.npz's arrays with the odd observations' moments those of the data and its
    mirror image: mean 0, variance var + mean^2."""
    signs = np.asarray(signs, np.float64)
    odd = signs < 0
    out = dict(norm)
    mean, var = np.asarray(norm["obs_mean"], np.float64), np.asarray(norm["obs_var"], np.float64)
    out["obs_var"] = np.where(odd, var + mean**2, var)
    out["obs_mean"] = np.where(odd, 0.0, mean)
    return out


def _read(source: Path) -> tuple[dict, dict, dict, dict]:

    files = [
        source / rundir.POLICY_JSON,
        source / rundir.POLICY_WEIGHTS,
        source / rundir.NORMALIZE,
        source / rundir.META,
    ]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise FileNotFoundError(
            f"{source}: no {', '.join(missing)} (a policy in the safe "
            f"format, e.g. after `python -m cpa_gym_agents export RUN`, is needed)"
        )
    spec = json.loads(files[0].read_text())
    if spec.get("format") != FORMAT:
        raise ValueError(f"{files[0]} is not a {FORMAT} file")
    if spec.get("algo") != "ppo":
        raise ValueError(
            f"{source} is a {str(spec.get('algo')).upper()} policy; "
            f"{MIRROR_POLICY} is PPO's (an actor-critic policy)"
        )
    if spec.get("policy_class") == MIRROR_POLICY:
        raise ValueError(f"{source} is a {MIRROR_POLICY} already")
    if spec.get("policy_class") != POLICY_CLASS:
        raise ValueError(
            f"{source}: policy_class must be {POLICY_CLASS!r}, got {spec.get('policy_class')!r}"
        )
    with np.load(files[1], allow_pickle=False) as z:
        weights = {k: z[k] for k in z.files}
    with np.load(files[2], allow_pickle=False) as z:
        norm = {k: z[k] for k in z.files}
    meta = json.loads(files[3].read_text())
    return spec, weights, norm, meta


def _obs_names(meta: dict, source: Path) -> tuple[str, ...]:

    if (meta.get("hyperparams") or {}).get("frame_stack", 1) not in (1, None):
        raise ValueError(
            f"{source} stacks observations (frame_stack "
            f"{meta['hyperparams']['frame_stack']}); only single-step policies "
            f"are symmetrized"
        )
    if not meta.get("env_id"):
        raise ValueError(f"{source}/meta.json names no task (env_id)")
    return obs_names_of(make_env(meta["env_id"], meta.get("env_kwargs")).unwrapped.cfg)


def _reference(source: Path, obs: np.ndarray, norm: dict, signs, act_signs) -> np.ndarray:
    """The symmetric policy's actions computed from the source network: the average of its
    action means at each normalised observation and at its mirror image, clipped."""
    import torch as th

    net = load_policy(source, normalize=False).model
    mean = np.asarray(norm["obs_mean"], np.float64)
    std = np.sqrt(np.asarray(norm["obs_var"], np.float64) + float(norm["epsilon"]))
    c = float(norm["clip_obs"])
    z = np.clip((obs - mean) / std, -c, c).astype(np.float32) if bool(norm["norm_obs"]) else obs

    def means(x):
        with th.no_grad():
            return net.get_distribution(th.as_tensor(x)).mode().numpy().astype(np.float64)

    ms, ma = np.asarray(signs, np.float32), np.asarray(act_signs, np.float64)
    return np.clip(0.5 * (means(z) + ma * means(z * ms)), -1.0, 1.0)


def _check_arguments(source: Path, out: Path, check) -> None:
    if not source.is_dir():
        raise FileNotFoundError(f"{source} is not a policy directory")
    if out.resolve() == source.resolve():
        raise ValueError("--out must be another directory than the source")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a directory")
    if not isinstance(check, int) or isinstance(check, bool) or check < 1:
        raise ValueError(f"check must be a positive int, got {check!r}")


def _differences(source: Path, out: Path, norm: dict, signs, check: int, seed: int):
    """(largest difference from the mirror average of the source network, largest
    asymmetry) of the policy written in ``out``, on ``check`` observations."""
    sym = load_policy(out)
    obs = check_observations(sym, check, seed).astype(np.float64)
    got = sym.act(obs.astype(np.float32)).astype(np.float64)
    want = _reference(source, obs, norm, signs, ACTION_SIGNS)
    mirrored = sym.act((obs * np.asarray(signs)).astype(np.float32)).astype(np.float64)
    return (
        float(np.max(np.abs(got - want))),
        float(np.max(np.abs(mirrored - np.asarray(ACTION_SIGNS) * got))),
    )


def _symmetric_spec_and_meta(source: Path, out: Path, spec: dict, meta: dict, signs):
    """The policy.json (without its check) and meta.json of the symmetric copy in ``out``:
    the mirror policy class, its signs, and the source's file hashes."""
    new_spec = dict(
        spec,
        policy_class=MIRROR_POLICY,
        policy_kwargs=dict(spec["policy_kwargs"], obs_signs=signs, act_signs=list(ACTION_SIGNS)),
        versions=policy_versions(),
    )
    hashes = {
        f"{n}_sha256": sha256_of(source / n)
        for n in (rundir.POLICY_JSON, rundir.POLICY_WEIGHTS, rundir.NORMALIZE)
    }
    new_spec["source"] = dict(symmetrized_from=str(source), **hashes)
    new_spec.pop("check", None)
    new_meta = dict(
        meta,
        symmetrized_from=dict(
            command=f"python -m cpa_gym_agents symmetrize {shlex.quote(str(source))} --out "
            f"{shlex.quote(str(out))}",
            source=str(source),
            **hashes,
        ),
    )
    return new_spec, new_meta


def symmetrize(source, out, *, check: int = 2000, seed: int = 0) -> dict:
    """Write the symmetric version of the safe-format PPO policy ``source`` into ``out``
    (module docstring). Returns {"out", "observations", "max_abs_difference",
    "max_asymmetry"}; raises ValueError, and removes ``out``'s policy.json, if the check
    fails."""
    source, out = Path(source), Path(out)
    _check_arguments(source, out, check)
    spec, weights, norm, meta = _read(source)
    signs = obs_signs(_obs_names(meta, source))
    if len(signs) != spec["observation_space"]["shape"][0]:
        raise ValueError(
            f"{source} observes {spec['observation_space']['shape'][0]} numbers, "
            f"its task {len(signs)}"
        )
    new_norm = symmetric_statistics(norm, signs)
    new_spec, new_meta = _symmetric_spec_and_meta(source, out, spec, meta, signs)

    out.mkdir(parents=True, exist_ok=True)
    spec_path = out / rundir.POLICY_JSON
    if spec_path.exists():
        spec_path.unlink()
    write_npz(out / rundir.POLICY_WEIGHTS, weights)
    write_npz(out / rundir.NORMALIZE, new_norm)
    write_json(out / rundir.META, new_meta)
    write_json(spec_path, new_spec)
    try:
        diff, asym = _differences(source, out, new_norm, signs, check, seed)
    except Exception:
        spec_path.unlink()
        raise
    if not (diff <= TOLERANCE and asym <= TOLERANCE):
        spec_path.unlink()
        raise ValueError(
            f"the symmetric policy in {out} does not act as the average of "
            f"{source}'s network over the mirror (largest difference {diff:.3g}, "
            f"asymmetry {asym:.3g}, > {TOLERANCE:g}): not written"
        )
    new_spec["check"] = {
        "observations": check,
        "seed": seed,
        "max_abs_difference": diff,
        "max_asymmetry": asym,
        "tolerance": TOLERANCE,
    }
    write_json(spec_path, new_spec)
    return {"out": out, "observations": check, "max_abs_difference": diff, "max_asymmetry": asym}


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents symmetrize", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("source", type=Path, help="a PPO MlpPolicy in the safe format")
    ap.add_argument("--out", type=Path, required=True, help="directory to write into")
    ap.add_argument(
        "--check",
        type=int,
        default=2000,
        metavar="N",
        help="observations the result is checked on (default 2000)",
    )
    a = ap.parse_args(argv)
    try:
        r = symmetrize(a.source, a.out, check=a.check)
    except (OSError, ValueError, TypeError) as e:
        from ..cli import one_line

        ap.error(one_line(e) or type(e).__name__)
    print(
        f"wrote {r['out']}: {MIRROR_POLICY} with {a.source}'s weights; on {r['observations']} "
        f"observations it acts as the mirror average of the source's network (largest "
        f"difference {r['max_abs_difference']:.3g}) and is symmetric (largest asymmetry "
        f"{r['max_asymmetry']:.3g})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
