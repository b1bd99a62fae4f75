"""The safe policy format's pieces: ``policy.json`` (how to rebuild the network: spaces,
policy class and keyword arguments) and ``normalize.npz`` (the VecNormalize statistics), read
and written with ``json`` and ``numpy`` only (``allow_pickle=False``), never ``pickle`` or
``torch.load``. ``loading.load_policy`` reads a policy with them; ``export`` writes one.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import numpy as np
from gymnasium import spaces

from .. import rundir
from .algos import MIRROR_POLICY, algo_class, check_algo

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ACTIVATIONS",
    "POLICY_CLASS",
    "NORMALIZE_KEYS",
    "read_normalize",
    "normalize_arrays",
    "policy_class_of",
    "policy_class_name",
]

#: ``policy.json``'s "format" and "format_version".
FORMAT = "cpa_gym_agents.policy"
FORMAT_VERSION = 1
#: The activation functions a ``policy.json`` may name (classes of ``torch.nn``).
ACTIVATIONS = (
    "Tanh",
    "ReLU",
    "ELU",
    "LeakyReLU",
    "GELU",
    "SiLU",
    "Sigmoid",
    "Softplus",
    "Mish",
    "SELU",
    "CELU",
    "Hardtanh",
    "Identity",
)
#: The SB3 policy class a ``policy.json`` may name (each algorithm's ``policy_aliases``).
POLICY_CLASS = "MlpPolicy"
#: The arrays of ``normalize.npz``.
NORMALIZE_KEYS = (
    "obs_mean",
    "obs_var",
    "obs_count",
    "ret_mean",
    "ret_var",
    "ret_count",
    "obs_low",
    "obs_high",
    "norm_obs",
    "norm_reward",
    "clip_obs",
    "clip_reward",
    "gamma",
    "epsilon",
)


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _float_list(xs) -> list:
    """Plain JSON numbers; the infinities, which JSON has no numbers for, as "inf"/"-inf"."""
    return [
        float(x) if np.isfinite(x) else ("inf" if x > 0 else "-inf")
        for x in np.asarray(xs, np.float64).ravel()
    ]


def space_to_json(space) -> dict:

    if type(space) is not spaces.Box or space.dtype != np.float32:
        raise ValueError(f"only float32 Box spaces can be exported, got {space}")
    return {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": "float32",
        "low": _float_list(space.low),
        "high": _float_list(space.high),
    }


def space_from_json(d, where: str):

    try:
        if d["type"] != "Box" or d["dtype"] != "float32":
            raise ValueError(f"only float32 Box spaces are supported, got {d['type']} {d['dtype']}")
        shape = tuple(int(n) for n in d["shape"])
        bounds = []
        for key in ("low", "high"):
            xs = [float(x) if isinstance(x, str) else x for x in d[key]]
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs):
                raise ValueError(f"{key} must be numbers")
            bounds.append(np.array(xs, np.float32).reshape(shape))
        return spaces.Box(low=bounds[0], high=bounds[1], shape=shape, dtype=np.float32)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: bad space {d!r}: {e}") from e


def _policy_kwargs(kw: dict, where: str) -> dict:
    """policy.json's "policy_kwargs" as the SB3 policy class takes them: the two classes it
    names by name (an activation function of ``ACTIVATIONS``, SB3's ``FlattenExtractor``)
    resolved from a fixed list, everything else plain JSON values."""
    import torch.nn as nn
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(kw, dict):
        raise ValueError(f"{where}: policy_kwargs must be a JSON object")
    kw = dict(kw)
    if "activation_fn" in kw:
        if kw["activation_fn"] not in ACTIVATIONS:
            raise ValueError(
                f"{where}: activation_fn {kw['activation_fn']!r} is not one of "
                f"{', '.join(ACTIVATIONS)}"
            )
        kw["activation_fn"] = getattr(nn, kw["activation_fn"])
    if "features_extractor_class" in kw:
        if kw["features_extractor_class"] != "FlattenExtractor":
            raise ValueError(
                f"{where}: features_extractor_class must be FlattenExtractor, "
                f"got {kw['features_extractor_class']!r}"
            )
        kw["features_extractor_class"] = FlattenExtractor
    return kw


def _build_network(spec: dict, weights_path: Path, device):
    """SB3's own policy module (the class the algorithm's ``policy_aliases`` name), built
    from policy.json and loaded with policy.npz's tensors: SB3's ``BasePolicy.load`` without
    its ``torch.load``."""
    import torch

    where = str(weights_path.with_name(rundir.POLICY_JSON))
    algo = check_algo(spec.get("algo"))
    cls = policy_class_of(algo, spec.get("policy_class"))
    if cls is None:
        raise ValueError(
            f"{where}: policy_class must be {POLICY_CLASS!r} (or {MIRROR_POLICY!r} "
            f"for PPO), got {spec.get('policy_class')!r}"
        )
    obs_space = space_from_json(spec.get("observation_space"), where)
    act_space = space_from_json(spec.get("action_space"), where)
    kwargs = _policy_kwargs(spec.get("policy_kwargs", {}), where)
    if not weights_path.is_file():
        raise FileNotFoundError(f"{where} has no weights (expected {weights_path})")
    try:
        with np.load(weights_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"could not read the weights {weights_path}: {e}") from e
    # Building the module draws its initial weights: leave the caller's torch RNG alone.
    with torch.random.fork_rng(devices=[]):
        try:
            net = cls(obs_space, act_space, lr_schedule=_no_schedule, **kwargs)
        except (TypeError, ValueError, AssertionError, KeyError) as e:
            raise ValueError(f"{where}: SB3's {cls.__name__} rejects the policy_kwargs: {e}") from e
    want = net.state_dict()
    if set(arrays) != set(want):
        raise ValueError(
            f"{weights_path} does not hold the tensors of the network {where} "
            f"describes (missing {sorted(set(want) - set(arrays))}, unexpected "
            f"{sorted(set(arrays) - set(want))})"
        )
    state = {}
    for k, t in want.items():
        a = arrays[k]
        if a.shape != tuple(t.shape) or a.dtype != np.dtype(str(t.dtype).split(".")[-1]):
            raise ValueError(
                f"{weights_path}: tensor {k} is {a.dtype} {a.shape}, the network "
                f"needs {t.dtype} {tuple(t.shape)}"
            )
        state[k] = torch.from_numpy(np.array(a))
    net.load_state_dict(state, strict=True)
    net = net.to(device)
    net.set_training_mode(False)
    return net


def policy_class_of(algo: str, name):
    """The SB3 policy class a policy.json's ``policy_class`` names for ``algo`` (None if
    it may not name it): the algorithm's ``MlpPolicy``, or PPO's ``MirrorMlpPolicy``."""
    if name == POLICY_CLASS:
        return algo_class(algo).policy_aliases[POLICY_CLASS]
    if name == MIRROR_POLICY and algo == "ppo":
        from .mirror import MirrorActorCriticPolicy

        return MirrorActorCriticPolicy
    return None


def policy_class_name(algo: str, cls) -> str | None:
    """policy.json's name of the SB3 policy class ``cls`` of ``algo`` (None: not exportable)."""
    for name in (POLICY_CLASS, MIRROR_POLICY):
        if policy_class_of(algo, name) is cls:
            return name
    return None


def _no_schedule(_progress: float) -> float:
    return 0.0  # the optimizer the policy class builds is never used


class _SpacesOnly:
    """Stands in for a VecEnv while ``VecNormalize.__init__`` reads the spaces; the loaded
    statistics then have no environment, as after unpickling (``set_venv`` attaches one)."""

    def __init__(self, observation_space, action_space):
        self.num_envs, self.render_mode = 1, None
        self.observation_space, self.action_space = observation_space, action_space

    def get_attr(self, name, indices=None):
        return [getattr(self, name)]


_STAT_ARRAYS = ("obs_mean", "obs_var", "obs_low", "obs_high")


def read_normalize(path: Path, n_obs: int, action_space=None):
    """normalize.npz as SB3's own ``VecNormalize`` (its ``normalize_obs`` is what acts), with
    no environment attached (as after unpickling) and ``training`` off."""
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"could not read VecNormalize statistics {path}: {e}") from e
    missing = [k for k in NORMALIZE_KEYS if k not in a]
    if missing:
        raise ValueError(
            f"{path} does not hold VecNormalize statistics (missing {', '.join(missing)})"
        )
    for k in NORMALIZE_KEYS:
        shape = (n_obs,) if k in _STAT_ARRAYS else ()
        if a[k].shape != shape or a[k].dtype.kind not in "fb":
            raise ValueError(
                f"{path} does not hold VecNormalize observation statistics for "
                f"{n_obs} observations ({k} is {a[k].dtype} {a[k].shape}, not a "
                f"number array of shape {shape})"
            )
    box = spaces.Box(
        low=a["obs_low"].astype(np.float32), high=a["obs_high"].astype(np.float32), dtype=np.float32
    )
    f = {k: float(a[k]) for k in ("clip_obs", "clip_reward", "gamma", "epsilon")}
    vn = VecNormalize(
        _SpacesOnly(box, action_space),
        training=False,
        norm_obs=bool(a["norm_obs"]),
        norm_reward=bool(a["norm_reward"]),
        **f,
    )
    vn.venv = None
    if vn.norm_obs:
        vn.obs_rms.mean = a["obs_mean"].astype(np.float64)
        vn.obs_rms.var = a["obs_var"].astype(np.float64)
        vn.obs_rms.count = float(a["obs_count"])
    vn.ret_rms.mean = np.float64(a["ret_mean"])
    vn.ret_rms.var = np.float64(a["ret_var"])
    vn.ret_rms.count = float(a["ret_count"])
    return vn


def normalize_arrays(vn) -> dict:
    """A VecNormalize's statistics and settings as normalize.npz's arrays (``read_normalize``
    reads them back)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    space = vn.observation_space
    rms = getattr(vn, "obs_rms", None)
    if vn.norm_obs and not isinstance(rms, RunningMeanStd):
        raise ValueError("only VecNormalize statistics of a Box observation can be exported")
    if rms is None:
        rms = RunningMeanStd(shape=space.shape)
    out = dict(
        obs_mean=np.asarray(rms.mean, np.float64),
        obs_var=np.asarray(rms.var, np.float64),
        obs_count=np.float64(rms.count),
        ret_mean=np.float64(vn.ret_rms.mean),
        ret_var=np.float64(vn.ret_rms.var),
        ret_count=np.float64(vn.ret_rms.count),
        obs_low=np.asarray(space.low, np.float32),
        obs_high=np.asarray(space.high, np.float32),
        norm_obs=np.bool_(vn.norm_obs),
        norm_reward=np.bool_(vn.norm_reward),
        clip_obs=np.float64(vn.clip_obs),
        clip_reward=np.float64(vn.clip_reward),
        gamma=np.float64(vn.gamma),
        epsilon=np.float64(vn.epsilon),
    )
    assert set(out) == set(NORMALIZE_KEYS)
    return out
