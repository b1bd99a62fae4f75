"""Trained SB3 policies behind the same ``predict`` interface as the baselines.

A policy is a network plus the VecNormalize statistics it was trained with. Load one with::

    from cpa_gym_agents import load_policy
    policy = load_policy("agents/pretrained/ppo")   # then action, _ = policy.predict(obs)

It comes in one of two forms (``cpa_gym_agents.rundir`` has the names):

* the safe format, ``policy.json`` + ``policy.npz`` + ``normalize.npz``: JSON saying how to
  rebuild the network and two numpy archives of numbers, read with ``allow_pickle=False``. Nothing
  in them is code; ``load_policy`` builds SB3's own policy class from the JSON and loads the tensors
  into it, so the actions are SB3's, bit for bit. The shipped policies are in this form, train.py
  writes it beside every final ``model.zip``, and ``python -m cpa_gym_agents.policies.export RUN``
  converts an existing run (``cpa_gym_agents.policies.export``);
* SB3's own files, ``model.zip`` + ``vecnormalize.pkl`` (and every checkpoint and
  ``eval/best_model.zip`` with its statistics, ``cpa_gym_agents.rundir.stats_for``). These are
  pickles: they load only with ``trust_pickle=True`` (see Security below).

``path`` is a policy or run directory, one of its safe files, a model file, or a model
file without its ``.zip``. A directory (or its ``model.zip``) with the safe files loads them; the
pickles only where there are no safe files. Without its statistics a policy sees
observations on the wrong scale (the shipped PPO then capsizes every episode), so missing
statistics are an error; ``normalize=False`` loads the raw policy on purpose.

What a policy observes comes with it. A step is 8 numbers (``OBS_NAMES[:8]``), 9 on a task with a
commanded heading (its heading error appended); a policy trained with ``observe_params=True`` also
sees the bicycle's summary (``PARAM_OBS_NAMES``), 13 or 14 numbers, and its ``env_kwargs`` say so
(``{"observe_params": True}``): ``cpa_gym_agents.evaluation.evaluate`` builds its environments with
them; so does one trained with the controller's memory in its observation (``observe_actions``,
``observe_integrals``: ``cpa_gym.envs.memory``), which its meta.json's ``env_kwargs`` say,
and one trained on ``observation="imu"`` (11 or 12 numbers a step: ``cpa_gym.envs.observation``).
A policy trained with ``frame_stack`` k > 1 (the rl-baselines3-zoo key, SB3's ``VecFrameStack``
over ``VecNormalize``) sees its last k normalised observations, oldest first, zeros before the
episode's first; ``predict`` keeps that history itself (per row, cleared where
``episode_start`` is true), exactly as ``VecFrameStack`` did in training. The frame stack is read
from the run's ``meta.json`` (and so is ``policy.env_id``, the task it was trained on, None without
one); the width of a step from the network, checked against meta.json's ``env_kwargs``.

The shipped policies are in ``PRETRAINED_DIR`` (``shipped_policies()`` lists them), inside
the package, so they are found in an installed wheel as well as in the repository.

Security: SB3 model files (a zip of pickled Python objects) and VecNormalize statistics (a
pickle) run whatever code they hold when they are loaded, so a policy file from an untrusted
source could do anything your account can. ``load_policy`` therefore never unpickles unless
asked: without ``trust_pickle=True`` (``--trust-pickle`` on the command lines) such files are
refused with ``PickleRefusedError`` before a byte of them is deserialised. The safe format
is read with ``json`` and ``numpy.load(allow_pickle=False)`` only: no pickle, no
``torch.load``.
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np

from cpa_gym.checks import is_integer
from cpa_gym.envs.memory import memory_names
from cpa_gym.envs.observation import base_names
from cpa_gym.envs.spec import PARAM_OBS_NAMES

from .. import rundir
from .acting import SB3Predict, one_torch_thread
from .algos import algo_class, algo_of_model, check_algo
from .safe_format import FORMAT, FORMAT_VERSION, _build_network, read_normalize, sha256_of

__all__ = ["SB3Policy", "load_policy", "PRETRAINED_DIR", "shipped_policies", "PickleRefusedError"]

PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "pretrained"


class PickleRefusedError(ValueError):
    """A policy file that is a pickle, not loaded because ``trust_pickle`` is false."""


#: The subfolders of ``PRETRAINED_DIR`` that ``shipped_policies`` lists on request.
SHIPPED_GROUPS = ("v0", "road")


def shipped_policies(version: str | None = None) -> dict[str, Path]:
    """The policies shipped in ``PRETRAINED_DIR``, by folder name: those of the current
    tasks (-v1), with ``version="v0"`` those of the -v0 tasks (``PRETRAINED_DIR/v0``, kept
    unchanged so that their numbers stay reproducible), with ``version="road"`` the variants
    trained on a road with friction (``PRETRAINED_DIR/road``)."""
    if version is not None and version not in SHIPPED_GROUPS:
        raise ValueError(
            f"no shipped policies of version {version!r} (known: {', '.join(SHIPPED_GROUPS)})"
        )
    root = PRETRAINED_DIR if version is None else PRETRAINED_DIR / version
    return {
        d.name: d
        for d in sorted(root.iterdir())
        if d.is_dir() and ((d / rundir.POLICY_JSON).is_file() or (d / rundir.MODEL).is_file())
    }


class SB3Policy(SB3Predict):
    """An SB3 policy network plus its VecNormalize (``None``: observations go in raw).

    ``act(obs, episode_start)`` maps a batch of raw observations to a batch of actions in
    [-1, 1]; ``predict`` is SB3's convention on top of it (``cpa_gym_agents.policies.acting``).

    ``model`` is anything with SB3's ``predict(obs, deterministic=True)`` and spaces: the
    loaded algorithm (``.zip`` files) or SB3's policy module rebuilt from the safe files.
    ``frame_stack``: how many observations the model sees at once (see the module
    docstring); ``env_kwargs``: the environment keywords its observation needs; ``env_id``:
    the task it was trained on (None if not recorded); ``pickled``: whether it was loaded
    from pickles (``trust_pickle=True``)."""

    def __init__(
        self,
        model,
        vec_normalize=None,
        name: str = "sb3",
        frame_stack: int = 1,
        env_kwargs: dict | None = None,
        env_id: str | None = None,
        pickled: bool = False,
    ):

        self.model, self.vec_normalize, self.name = model, vec_normalize, name
        n = int(model.observation_space.shape[0])
        if not is_integer(frame_stack) or frame_stack < 1 or n % frame_stack:
            raise ValueError(
                f"frame_stack must be a positive divisor of the model's "
                f"{n} observations, got {frame_stack!r}"
            )
        self.frame_stack, self.obs_size = int(frame_stack), n // int(frame_stack)
        self.env_kwargs = dict(env_kwargs or {})
        self.env_id, self.pickled = env_id, bool(pickled)
        self._stack = None

    def reset(self, n_envs: int) -> None:
        """Clear the frame-stack history (``n_envs`` episodes start)."""
        self._stack = None

    def normalize(self, obs):
        # VecNormalize's own method, so loaded policies act exactly as in training.
        """``obs`` normalised with the training statistics (unchanged without them)."""
        return obs if self.vec_normalize is None else self.vec_normalize.normalize_obs(obs)

    def stacked(self, obs, episode_start=None):
        """``obs`` (rows x obs_size, normalised) appended to each row's history, as
        ``VecFrameStack`` does: (rows x frame_stack * obs_size)."""
        n, k = obs.shape[0], self.frame_stack
        new = self._stack is None or self._stack.shape[0] != n
        if new:
            self._stack = np.zeros((n, k * self.obs_size), np.float32)
        else:
            self._stack = np.roll(self._stack, -self.obs_size, axis=1)
            if episode_start is not None:
                self._stack[np.asarray(episode_start, bool).reshape(n)] = 0.0
        self._stack[:, -self.obs_size :] = obs
        return self._stack.copy()

    def act(self, obs, episode_start=None, deterministic=True):
        """Deterministic actions in [-1, 1] for a batch of observations; ``episode_start`` marks
        rows whose frame stack restarts."""
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        if obs.ndim != 2 or obs.shape[1] != self.obs_size:
            need = "".join(f", {k}={v!r}" for k, v in self.env_kwargs.items())
            raise ValueError(
                f"policy {self.name!r} observes {self.obs_size} numbers a step"
                f"{' (env keywords' + need + ')' if need else ''}; got "
                f"observations of shape {obs.shape}"
            )
        x = self.normalize(obs)
        if self.frame_stack > 1:
            x = self.stacked(x, episode_start)
        with one_torch_thread():
            act, _ = self.model.predict(x, deterministic=bool(deterministic))
        return np.clip(np.asarray(act, dtype=np.float32).reshape(obs.shape[0], -1), -1, 1)


def _not_found(e: FileNotFoundError, path) -> FileNotFoundError:
    names = ", ".join(shipped_policies()) or "none"
    return FileNotFoundError(f"{e}; the shipped policies ({names}) are in {PRETRAINED_DIR}")


def load_policy(
    path: str | os.PathLike,
    algo: str | None = None,
    device: str = "cpu",
    normalize: bool = True,
    trust_pickle: bool = False,
) -> SB3Policy:
    """Load a trained policy (see the module docstring).

    ``algo`` defaults to the policy's own record (policy.json, else meta.json, else what the
    model file says). ``trust_pickle``: also load SB3 ``.zip`` / ``.pkl`` files, which are
    pickles and run whatever code they hold; without it they raise ``PickleRefusedError``
    (a ``ValueError``) saying so and how to convert them. Raises ``FileNotFoundError`` when
    there is no policy, or no statistics and ``normalize`` is true, and ``ValueError`` with
    the reason when a file is corrupt or does not fit the CPA bicycle tasks."""
    if not isinstance(path, (str, Path)):
        raise TypeError(f"path must be a str or Path, got {type(path).__name__}")
    for flag, v in (("normalize", normalize), ("trust_pickle", trust_pickle)):
        if not isinstance(v, bool):
            raise TypeError(f"{flag} must be a bool, got {type(v).__name__}")
    safe_dir, model_path = _locate(path)
    if safe_dir is not None:
        return _load_safe(safe_dir, algo, device, normalize)
    assert model_path is not None  # _locate gives one of the two
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"{model_path} is not an SB3 model file (not a zip archive)")
    if not trust_pickle:
        raise PickleRefusedError(_refusal(model_path))
    return _load_pickled(model_path, algo, device, normalize)


def _locate(path) -> tuple[Path | None, Path | None]:
    """(directory of the safe files, None) or (None, the SB3 model file) that ``path``
    names; FileNotFoundError if neither."""
    p = Path(path)
    if p.is_dir() and (p / rundir.POLICY_JSON).is_file():
        return p, None
    if p.is_file() and p.name in rundir.SAFE_FILES:
        return p.parent, None
    try:
        if p.is_dir() and not (p / rundir.MODEL).exists():
            raise FileNotFoundError(
                f"{p} is a directory without a {rundir.POLICY_JSON} or a "
                f"{rundir.MODEL} (not a policy or run directory)"
            )
        model_path = rundir.model_file(p)
    except FileNotFoundError as e:
        raise _not_found(e, path) from None
    # A run's final model.zip and its safe export are the same policy: prefer the export.
    if model_path.name == rundir.MODEL and (model_path.parent / rundir.POLICY_JSON).is_file():
        return model_path.parent, None
    return None, model_path


def _refusal(model_path: Path) -> str:
    stats = rundir.stats_for(model_path)
    what = f"{model_path} is a pickle (an SB3 model .zip holds pickled Python objects"
    what += f"; {stats.name} beside it is a pickle too)" if stats.exists() else ")"
    run = model_path.parent if model_path.name == rundir.MODEL else None
    convert = (
        f"python -m cpa_gym_agents export {run}"
        if run is not None
        else f"python -m cpa_gym_agents export {model_path} --out DIR"
    )
    return (
        f"{what}: loading it runs whatever code it holds, so it is not loaded unless you "
        f"trust its source. If you do, convert it once with `{convert}` (writes "
        f"{', '.join(rundir.SAFE_FILES)}, which load without unpickling), or load it as it "
        f"is with load_policy(..., trust_pickle=True) (on the command line: "
        f"--trust-pickle)"
    )


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: {what} must be a JSON object, got {type(data).__name__}")
    return data


def _read_meta(run: Path) -> dict:
    meta_path = run / rundir.META
    return _read_json(meta_path, "meta.json") if meta_path.is_file() else {}


# --------------------------------------------------------------------------- pickles
def _load_pickled(model_path: Path, algo, device, normalize) -> SB3Policy:
    """SB3's own files: unpickles ``model_path`` and its statistics (trusted by the caller)."""
    stats_path = rundir.stats_for(model_path)
    if normalize and not stats_path.is_file():
        raise FileNotFoundError(
            f"{model_path} has no VecNormalize statistics (expected {stats_path}); without "
            f"them the policy sees unnormalised observations. Pass normalize=False to load "
            f"it raw on purpose"
        )
    meta = _read_meta(rundir.run_dir_of(model_path))
    algo = check_algo(algo or meta.get("algo") or algo_of_model(model_path) or "ppo")
    try:
        model = algo_class(algo).load(model_path, device=device)
    except Exception as e:  # SB3 raises many types for a damaged archive
        raise ValueError(f"could not load {algo.upper()} model from {model_path}: {e}") from e
    k, n_obs, env_kwargs = _observation_of(model, model_path, meta)
    vn = None
    if normalize:
        try:
            with open(stats_path, "rb") as f:
                vn = pickle.load(f)
        except Exception as e:
            raise ValueError(f"could not read VecNormalize statistics {stats_path}: {e}") from e
        rms = getattr(vn, "obs_rms", None)
        if not hasattr(vn, "normalize_obs") or (
            getattr(vn, "norm_obs", True) and np.shape(getattr(rms, "mean", ())) != (n_obs,)
        ):
            raise ValueError(
                f"{stats_path} does not hold VecNormalize observation statistics "
                f"for {n_obs} observations"
            )
    return SB3Policy(
        model,
        vn,
        name=meta.get("name", algo),
        frame_stack=k,
        env_kwargs=env_kwargs,
        env_id=meta.get("env_id"),
        pickled=True,
    )


# --------------------------------------------------------------------------- safe format
def _check_fresh(d: Path, spec: dict) -> None:
    """A run directory whose model.zip (or statistics) is no longer the one policy.json was
    exported from (a rerun, a resumed run that stopped before its export) is an error, not a
    silent load of the older policy."""
    src = spec.get("source") or {}
    for name, key in ((rundir.MODEL, "model_sha256"), (rundir.STATS, "stats_sha256")):
        f = d / name
        want = src.get(key)
        if src.get("model") == rundir.MODEL and want and f.is_file() and sha256_of(f) != want:
            raise ValueError(
                f"{d / rundir.POLICY_JSON} was exported from another {name} than "
                f"the one beside it; re-export with `python -m cpa_gym_agents export "
                f"{d}`"
            )


def _load_safe(d: Path, algo, device, normalize) -> SB3Policy:
    spec_path = d / rundir.POLICY_JSON
    spec = _read_json(spec_path, "policy.json")
    if spec.get("format") != FORMAT or spec.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{spec_path} is not a {FORMAT} file of version {FORMAT_VERSION} "
            f"(format {spec.get('format')!r}, version "
            f"{spec.get('format_version')!r})"
        )
    saved = check_algo(spec.get("algo"))
    if algo is not None and check_algo(algo) != saved:
        raise ValueError(f"{spec_path} is a {saved.upper()} policy, not {check_algo(algo)}")
    _check_fresh(d, spec)
    net = _build_network(spec, d / rundir.POLICY_WEIGHTS, device)
    meta = _read_meta(d)
    k, n_obs, env_kwargs = _observation_of(net, spec_path, meta)
    vn = None
    if normalize:
        stats_path = d / rundir.NORMALIZE
        if not stats_path.is_file():
            raise FileNotFoundError(
                f"{spec_path} has no VecNormalize statistics (expected {stats_path}); without "
                f"them the policy sees unnormalised observations. Pass normalize=False to load "
                f"it raw on purpose"
            )
        vn = read_normalize(stats_path, n_obs, net.action_space)
    return SB3Policy(
        net,
        vn,
        name=meta.get("name", saved),
        frame_stack=k,
        env_kwargs=env_kwargs,
        env_id=meta.get("env_id"),
        pickled=False,
    )


def _is_path_task(meta) -> bool:
    """Whether a run's meta.json names the path-following task."""
    env_id = meta.get("env_id")
    return (
        bool(env_id)
        and env_id in gym.registry
        and str(gym.registry[env_id].entry_point).startswith("cpa_gym.envs.path:")
    )


def _observation_of(model, model_path, meta) -> tuple[int, int, dict]:
    """(frame_stack, observations per frame, env keywords) of a loaded model: the frame
    stack from the run's meta.json (1 without one), the rest from the model's shape."""
    hp = meta.get("hyperparams") or {}
    k = hp.get("frame_stack") or 1
    if not is_integer(k) or k < 1:
        raise ValueError(
            f"meta.json of {model_path}: frame_stack must be a positive int, got {k!r}"
        )
    shape = model.observation_space.shape
    if _is_path_task(meta):
        from cpa_gym.envs import PathConfig

        kw = {key: v for key, v in (meta.get("env_kwargs") or {}).items() if key == "preview"}
        per = PathConfig.from_kwargs(**kw).n_obs
        if shape != (k * per,) or model.action_space.shape != (2,):
            raise ValueError(
                f"{model_path} was trained on observations "
                f"{model.observation_space}, not the path task's ({k} x {per},)"
            )
        return k, per, kw
    # The 8 balance numbers (11 with observation="imu"), + 1 on tasks with a commanded
    # heading (heading_error), each + the bicycle's summary with observe_params, + the
    # memory that meta.json says (observe_actions, observe_integrals: cpa_gym.envs.memory).
    said = meta.get("env_kwargs") or {}
    keep = ("observe_actions", "observe_integrals", "observation")
    own = {key: said[key] for key in keep if said.get(key) not in (None, False, 0, "state")}
    base = len(base_names(said.get("observation", "state"), False))
    extra = len(PARAM_OBS_NAMES)
    sizes = {}
    for heading in (False, True):
        n_mem = len(
            memory_names(
                int(own.get("observe_actions", 0)),
                bool(own.get("observe_integrals", False)),
                heading,
            )
        )
        for observe in (False, True):
            sizes[base + heading + extra * observe + n_mem] = observe
    per = shape[0] // k if len(shape) == 1 and shape[0] % k == 0 else -1
    if per not in sizes or model.action_space.shape != (2,):
        per_frame = " or ".join(map(str, sizes))
        where = "from its meta.json" if meta else "no meta.json beside it, so 1"
        raise ValueError(
            f"{model_path} was trained on observations {model.observation_space} and actions "
            f"{model.action_space}, not the CPA bicycle tasks' ({k} x {per_frame},) and (2,) "
            f"(frame_stack {k}: {where})"
        )
    observe = sizes[per]
    if meta and bool(said.get("observe_params", False)) != observe:
        # without a meta.json the shape alone decides
        raise ValueError(
            f"{model_path} observes {per} numbers a step, but its meta.json says "
            f"observe_params={said.get('observe_params', False)!r}"
        )
    return k, per, ({"observe_params": True} if observe else {}) | own
