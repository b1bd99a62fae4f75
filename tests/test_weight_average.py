"""``cpa_gym_agents.selection.averaging``: the mean of a run's checkpoint weights, read without
running a pickle, written in the safe format."""

from __future__ import annotations

import io
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest
import torch

from cpa_gym_agents import rundir
from cpa_gym_agents.policies.loading import PRETRAINED_DIR, load_policy
from cpa_gym_agents.selection.averaging import (
    average_weights,
    checkpoint_weights,
    main,
    weight_average,
)


def _zip_with(path, payload: bytes):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("policy.pth", payload)
        z.writestr("data", "{}")


def _state_dict_bytes(weights: dict) -> bytes:
    buf = io.BytesIO()
    torch.save({k: torch.as_tensor(v) for k, v in weights.items()}, buf)
    return buf.getvalue()


@pytest.fixture
def run(tmp_path):
    """A run directory: the shipped robust policy as its end, and two checkpoints whose
    tensors are the end's plus 1 and plus 2 everywhere."""
    d = tmp_path / "run"
    shutil.copytree(PRETRAINED_DIR / "robust", d)
    with np.load(d / rundir.POLICY_WEIGHTS) as z:
        end = {k: z[k] for k in z.files}
    (d / rundir.CHECKPOINTS).mkdir()
    for steps, shift in ((1000, 1.0), (2000, 2.0)):
        _zip_with(
            rundir.checkpoint_model(d, steps),
            _state_dict_bytes({k: v + np.float32(shift) for k, v in end.items()}),
        )
    return d, end


def test_average_is_the_elementwise_mean_and_loads(run, tmp_path):
    d, end = run
    out = tmp_path / "avg"
    r = weight_average(d, out, [2000, 1000])
    with np.load(out / rundir.POLICY_WEIGHTS) as z:
        for k, v in end.items():
            np.testing.assert_allclose(z[k], v + np.float32(1.0), rtol=0, atol=1e-6)
            assert z[k].dtype == v.dtype
    assert r["largest_change"] == pytest.approx(1.0, abs=1e-6)
    meta = json.loads((out / rundir.META).read_text())
    files = [f["file"] for f in meta["weight_average"]["files"]]
    assert [n.rsplit("/", 1)[-1] for n in files] == [
        "ckpt_1000_steps.zip",
        "ckpt_2000_steps.zip",
        "policy.npz",
    ]
    assert "--steps 1000 2000" in meta["weight_average"]["command"]
    assert (out / rundir.NORMALIZE).read_bytes() == (d / rundir.NORMALIZE).read_bytes()
    pol = load_policy(out)
    assert pol.act(np.zeros((1, 9), np.float32)).shape == (1, 2)


def test_average_of_one_checkpoint_equal_to_the_end_is_the_end(run, tmp_path):
    d, end = run
    _zip_with(rundir.checkpoint_model(d, 3000), _state_dict_bytes(end))
    weight_average(d, tmp_path / "same", [3000])
    obs = np.random.default_rng(0).normal(size=(200, 9)).astype(np.float32)
    np.testing.assert_array_equal(load_policy(tmp_path / "same").act(obs), load_policy(d).act(obs))


def test_mismatched_tensors_are_refused():
    a = {"w": np.zeros((2, 3), np.float32)}
    with pytest.raises(ValueError, match="shape"):
        average_weights([a, {"w": np.zeros((3, 2), np.float32)}], ["a", "b"])
    with pytest.raises(ValueError, match="other tensors"):
        average_weights([a, {"v": np.zeros((2, 3), np.float32)}], ["a", "b"])


class _Planted:
    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(_Planted.target),))


def test_a_planted_pickle_is_refused_and_runs_nothing(tmp_path):
    _Planted.target = str(tmp_path / "pwned")
    bad = tmp_path / "ckpt.zip"
    _zip_with(bad, pickle.dumps({"w": _Planted()}))
    with pytest.raises(ValueError, match="not a plain state_dict"):
        checkpoint_weights(bad)
    assert not (tmp_path / "pwned").exists()
    pickle.loads(pickle.dumps(_Planted()))  # the payload does run when unpickled
    assert (tmp_path / "pwned").exists()


def test_bad_arguments_say_what_is_wrong(run, tmp_path, capsys):
    d, _ = run
    with pytest.raises(FileNotFoundError, match="ckpt_1500_steps.zip.*1000, 2000"):
        weight_average(d, tmp_path / "x", [1500])
    with pytest.raises(ValueError, match="positive ints"):
        weight_average(d, tmp_path / "x", [])
    with pytest.raises(ValueError, match="twice"):
        weight_average(d, tmp_path / "x", [1000, 1000])
    with pytest.raises(ValueError, match="other than the run"):
        weight_average(d, d, [1000])
    spec = json.loads((d / rundir.POLICY_JSON).read_text())
    spec["policy_kwargs"]["activation_fn"] = "NoSuchActivation"
    (d / rundir.POLICY_JSON).write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="NoSuchActivation"):
        weight_average(d, tmp_path / "z", [1000])
    assert not (tmp_path / "z" / rundir.POLICY_JSON).exists()  # nothing loadable left
    (d / rundir.POLICY_JSON).unlink()
    assert main([str(d), "--steps", "1000", "--out", str(tmp_path / "y")]) == 2
    assert "python -m cpa_gym_agents export" in capsys.readouterr().err
