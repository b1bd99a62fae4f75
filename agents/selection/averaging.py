"""The average of a training run's last checkpoints' weights, as a policy in the safe format.

    python -m cpa_gym_agents weight-average RUN --steps 1599488 1699456 1799424 1899392 --out DEST

``RUN`` is a finished ``train.py`` run: its safe export of the end (``policy.json``, ``policy.npz``,
``normalize.npz``, ``meta.json``; train.py writes them, else ``python -m
cpa_gym_agents.policies.export RUN``) and its checkpoints (``--checkpoint-every``). ``DEST`` gets
the element-wise mean of every tensor of the policy's ``state_dict`` (the value network's too) over
the checkpoints written after ``--steps`` env steps (the numbers in their file names,
``checkpoints/ckpt_<steps>_steps.zip``) and the end of the run, each weighing the same, with the
end's observation statistics and its ``policy.json``.

Why: late in a PPO run the weights wander about a good region, and the deterministic
policy's success at the hardest speeds moves by several points between checkpoints 100k
steps apart. Their mean (stochastic weight averaging, Izmailov et al. 2018, here with the
run's own schedule) is the centre of that wandering. ``docs/selection.md`` has what it did
for the robust recipe: not a better count over seeds, one better policy.

No pickle is run. A checkpoint is SB3's zip, and only its ``policy.pth`` is read, with
``torch.load(weights_only=True)``, which builds tensors and refuses any other object; the
VecNormalize pickles are not read (the end's statistics come from ``normalize.npz``). Every
checkpoint must hold exactly the end's tensor names and shapes. ``meta.json`` is the run's,
with a ``weight_average`` record: the command, and the files averaged with their SHA-256.
"""

from __future__ import annotations

import argparse
import io
import json
import shlex
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np

from cpa_gym.checks import is_integer

from .. import rundir
from ..policies.export import write_json, write_npz
from ..policies.loading import load_policy
from ..policies.safe_format import FORMAT, sha256_of
from ..provenance import policy_versions

__all__ = ["checkpoint_weights", "average_weights", "weight_average", "main"]


def checkpoint_weights(path) -> dict[str, np.ndarray]:
    """The policy tensors of an SB3 checkpoint zip (its ``policy.pth``), read without
    unpickling anything but tensors."""
    import torch as th

    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not an SB3 model file (not a zip archive)")
    with zipfile.ZipFile(path) as z:
        if "policy.pth" not in z.namelist():
            raise ValueError(f"{path} holds no policy.pth (not an SB3 model file)")
        raw = z.read("policy.pth")
    try:
        sd = th.load(io.BytesIO(raw), weights_only=True, map_location="cpu")
    except Exception as e:
        raise ValueError(
            f"{path}: its policy.pth is not a plain state_dict of tensors ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(sd, dict) or not all(isinstance(v, th.Tensor) for v in sd.values()):
        raise ValueError(f"{path}: its policy.pth is not a state_dict of tensors")
    return {k: v.detach().numpy() for k, v in sd.items()}


def average_weights(sets: list[dict], names: list[str]) -> dict[str, np.ndarray]:
    """The element-wise mean (in float64, stored in each tensor's dtype) of weight sets that
    all have the first set's tensor names and shapes; ``names`` say which set is which in
    the error."""
    if not sets:
        raise ValueError("no weights to average")
    ref = sets[0]
    for w, name in zip(sets[1:], names[1:], strict=False):
        if sorted(w) != sorted(ref):
            raise ValueError(
                f"{name} has other tensors than {names[0]}: {sorted(set(w) ^ set(ref))}"
            )
        bad = [k for k in ref if np.shape(w[k]) != np.shape(ref[k])]
        if bad:
            raise ValueError(
                f"{name}: tensor {bad[0]} has shape {np.shape(w[bad[0]])}, "
                f"{names[0]} {np.shape(ref[bad[0]])}"
            )
    return {
        k: np.mean([np.asarray(w[k], np.float64) for w in sets], axis=0).astype(ref[k].dtype)
        for k in ref
    }


def _checkpoints(run: Path, steps) -> list[Path]:

    if isinstance(steps, (str, bytes)) or not hasattr(steps, "__iter__"):
        raise TypeError(f"steps must be a list of ints, got {type(steps).__name__}")
    steps = list(steps)
    if not steps or not all(is_integer(s) and s > 0 for s in steps):
        raise ValueError(f"steps must be positive ints naming checkpoints, got {steps!r}")
    if len(set(steps)) != len(steps):
        raise ValueError(f"steps names a checkpoint twice: {steps!r}")
    paths = [rundir.checkpoint_model(run, s) for s in sorted(steps)]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        have = sorted(
            s
            for s in (rundir.checkpoint_steps(p) for p in (run / rundir.CHECKPOINTS).glob("*.zip"))
            if s is not None
        )
        raise FileNotFoundError(
            f"{run}: no checkpoint {', '.join(missing)}; it has those after "
            f"{have or 'no'} steps (train.py --checkpoint-every writes them)"
        )
    return paths


def weight_average(run, out, steps) -> dict:
    """Write the average of ``run``'s checkpoints after ``steps`` (a list of ints) env steps
    and its end into ``out`` (module docstring). Returns {"out", "averaged" (file names),
    "largest_change" (the largest |difference| of a tensor entry from the end's)}."""
    run, out = Path(run), Path(out)
    end = [
        run / f for f in (rundir.POLICY_JSON, rundir.POLICY_WEIGHTS, rundir.NORMALIZE, rundir.META)
    ]
    missing = [f.name for f in end if not f.is_file()]
    if missing:
        raise FileNotFoundError(
            f"{run}: no {', '.join(missing)} (a finished run with its safe "
            f"export is needed: python -m cpa_gym_agents export {run})"
        )
    if out.exists() and (not out.is_dir() or out.resolve() == run.resolve()):
        raise ValueError(f"--out must be a new or existing directory other than the run, got {out}")
    ckpts = _checkpoints(run, steps)
    spec = json.loads(end[0].read_text())
    if spec.get("format") != FORMAT:
        raise ValueError(f"{end[0]} is not a {FORMAT} file")
    with np.load(end[1], allow_pickle=False) as z:
        final = {k: z[k] for k in z.files}
    files = [str(p) for p in ckpts] + [str(end[1])]  # in the order of training
    avg = average_weights([final] + [checkpoint_weights(p) for p in ckpts], files[-1:] + files[:-1])
    out.mkdir(parents=True, exist_ok=True)
    if (out / rundir.POLICY_JSON).exists():
        (out / rundir.POLICY_JSON).unlink()  # nothing loadable until the rest is written
    write_npz(out / rundir.POLICY_WEIGHTS, avg)
    rundir.atomic_write(out / rundir.NORMALIZE, lambda p: shutil.copyfile(end[2], p))
    meta = json.loads(end[3].read_text())
    meta["weight_average"] = {
        "command": shlex.join(
            [
                "python",
                "-m",
                "cpa_gym_agents",
                "weight-average",
                str(run),
                "--steps",
                *map(str, sorted(steps)),
                "--out",
                str(out),
            ]
        ),
        "files": [{"file": n, "sha256": sha256_of(Path(n))} for n in files],
        "statistics": {"file": str(end[2]), "sha256": sha256_of(end[2])},
    }
    write_json(out / rundir.META, meta)
    # The end's export check compared it with the end's SB3 model, not this policy.
    spec.pop("check", None)
    spec["source"] = {"weight_average": meta["weight_average"]}
    spec["versions"] = policy_versions()
    write_json(out / rundir.POLICY_JSON, spec)
    try:
        load_policy(out)  # it loads, or the error says why and nothing loadable is left
    except Exception:
        (out / rundir.POLICY_JSON).unlink()
        raise
    change = max(float(np.max(np.abs(avg[k].astype(np.float64) - final[k]))) for k in avg)
    return {"out": out, "averaged": files, "largest_change": change}


def main(argv=None) -> int:
    """The command line (see the module's docstring); returns the exit status."""
    ap = argparse.ArgumentParser(
        prog="python -m cpa_gym_agents weight-average", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("run", help="a finished train.py run directory with checkpoints")
    ap.add_argument(
        "--steps",
        type=int,
        nargs="+",
        required=True,
        help="the checkpoints to average with the end, by the env steps in their names",
    )
    ap.add_argument("--out", required=True, help="directory of the averaged policy")
    a = ap.parse_args(argv)
    try:
        r = weight_average(a.run, a.out, a.steps)
    except (FileNotFoundError, ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"{r['out']}: the mean of {len(r['averaged'])} weight sets "
        f"({', '.join(Path(n).name for n in r['averaged'])}); largest change from the end's "
        f"weights {r['largest_change']:.3g}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
