"""Policy files that cannot run code: the safe format (policy.json +
policy.npz + normalize.npz) round-trips and acts exactly as the SB3 model it was exported
from; the shipped policies are in it and load without a single unpickling; SB3's pickles load
only with trust_pickle=True, and a planted pickle that would write a file is refused with
the reason and writes nothing."""

import base64
import json
import pickle
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO, SAC, TD3  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # noqa: E402

from cpa_gym_agents import rundir  # noqa: E402
from cpa_gym_agents.policies.export import export_policy, policy_spec  # noqa: E402
from cpa_gym_agents.policies.export import main as export_main
from cpa_gym_agents.policies.loading import (  # noqa: E402
    PRETRAINED_DIR,
    PickleRefusedError,
    _observation_of,
    load_policy,
    shipped_policies,
)
from cpa_gym_agents.tasks import make_sb3_env, make_vec_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV = "CPABicycle-v0"
EXPECTED = Path(__file__).with_name("shipped_policy_actions.json")


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _observations(n_random=400, seed=0):
    """Random observations within the task's observation space, then real ones from
    random-action episodes (off the training mean, so the statistics matter)."""
    venv = make_vec_env(ENV, 8)
    space = venv.single_observation_space
    rng = np.random.default_rng(seed)
    rows = [rng.uniform(space.low, space.high, (n_random, 8)).astype(np.float32)]
    obs, _ = venv.reset(seed=123)
    for _ in range(25):
        rows.append(obs)
        obs, *_ = venv.step(rng.uniform(-1, 1, (8, 2)).astype(np.float32))
    return np.concatenate(rows).astype(np.float32)


OBS = _observations()


def _save_sb3_run(run: Path, algo: str, learn: int = 0, name: str = "tiny"):
    """A run directory saved the SB3 way (model.save, VecNormalize.save) + a meta.json;
    returns the in-memory model and VecNormalize."""
    venv = VecNormalize(VecMonitor(make_sb3_env(ENV, 4, 0, {})), gamma=0.99)
    cls = {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]
    kw = dict(n_steps=64, batch_size=64, n_epochs=1) if algo == "ppo" else dict(buffer_size=1000)
    pk = dict(net_arch=[32, 32]) if algo == "td3" else dict(net_arch=[32, 32], log_std_init=-1.0)
    model = cls("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs=pk, **kw)
    if learn:
        model.learn(learn)
    else:  # untrained, but statistics that are not the identity
        venv.reset()
        rng = np.random.default_rng(1)
        for _ in range(30):
            venv.step(rng.uniform(-1, 1, (4, 2)).astype(np.float32))
    run.mkdir(parents=True, exist_ok=True)
    model.save(run / rundir.MODEL)
    venv.save(str(run / rundir.STATS))
    (run / rundir.META).write_text(
        json.dumps({"algo": algo, "name": name, "env_id": ENV, "env_kwargs": {}})
    )
    return model, venv


def _sb3_actions(model, venv, obs=OBS):
    return np.clip(model.predict(venv.normalize_obs(obs), deterministic=True)[0], -1, 1)


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("ppo") / "run"
    model, venv = _save_sb3_run(run, "ppo", learn=512)
    return run, _sb3_actions(model, venv), venv


def _safe_copy(run: Path, dest: Path) -> Path:
    """Only the safe files and meta.json: no pickle to fall back on."""
    dest.mkdir(parents=True)
    for name in (*rundir.SAFE_FILES, rundir.META):
        shutil.copy(run / name, dest / name)
    return dest


# --------------------------------------------------------------------------- round trip
def test_round_trip_writes_numbers_only_and_loads_without_the_pickles(ppo_run, tmp_path):
    run, want, venv = ppo_run
    src = tmp_path / "run"
    shutil.copytree(run, src)
    r = export_policy(src)
    assert r["max_abs_difference"] == 0.0 and r["observations"] == 2000
    safe = _safe_copy(src, tmp_path / "safe")
    # Nothing but JSON and numeric arrays, readable without allow_pickle.
    spec = json.loads((safe / rundir.POLICY_JSON).read_text())
    assert (spec["algo"], spec["policy_class"]) == ("ppo", "MlpPolicy")
    assert spec["policy_kwargs"]["net_arch"] == [32, 32]
    assert spec["policy_kwargs"]["log_std_init"] == -1.0
    assert spec["policy_kwargs"]["activation_fn"] == "Tanh"
    assert spec["observation_space"]["shape"] == [8] and spec["action_space"]["low"] == [-1, -1]
    assert spec["check"]["max_abs_difference"] == 0.0
    for f in (rundir.POLICY_WEIGHTS, rundir.NORMALIZE):
        with np.load(safe / f, allow_pickle=False) as z:
            assert all(z[k].dtype.kind in "fb" for k in z.files)
    with np.load(safe / rundir.NORMALIZE, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["obs_mean"], venv.obs_rms.mean)
        np.testing.assert_array_equal(z["obs_var"], venv.obs_rms.var)
        assert (float(z["epsilon"]), float(z["clip_obs"]), bool(z["norm_obs"])) == (
            venv.epsilon,
            venv.clip_obs,
            True,
        )

    rng_before = torch.get_rng_state()
    pol = load_policy(safe)
    assert torch.equal(torch.get_rng_state(), rng_before)  # building it drew nothing of ours
    assert (pol.name, pol.env_id, pol.frame_stack, pol.obs_size, pol.env_kwargs, pol.pickled) == (
        "tiny",
        ENV,
        1,
        8,
        {},
        False,
    )
    np.testing.assert_array_equal(pol.act(OBS), want)
    np.testing.assert_array_equal(load_policy(safe / rundir.POLICY_JSON).act(OBS), want)
    # normalize is VecNormalize's, bit for bit, and the statistics are the run's.
    np.testing.assert_array_equal(pol.normalize(OBS), venv.normalize_obs(OBS))
    assert pol.normalize(OBS).dtype == np.float32
    pol.reset(4)
    assert pol.act(OBS[:4], np.ones(4, bool)).shape == (4, 2)
    raw = load_policy(safe, normalize=False)
    assert raw.vec_normalize is None and not np.array_equal(raw.act(OBS), want)
    (safe / rundir.NORMALIZE).unlink()
    with pytest.raises(FileNotFoundError, match="normalize=False"):
        load_policy(safe)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_the_export_acts_exactly_as_the_sb3_model(algo, ppo_run, tmp_path):
    if algo == "ppo":
        src = tmp_path / "run"
        shutil.copytree(ppo_run[0], src)
        want = ppo_run[1]
    else:
        src = tmp_path / algo
        want = _sb3_actions(*_save_sb3_run(src, algo))
    trusted = load_policy(src, trust_pickle=True)
    assert trusted.pickled
    np.testing.assert_array_equal(trusted.act(OBS), want)
    export_policy(src)
    safe = load_policy(_safe_copy(src, tmp_path / "safe"))
    assert not safe.pickled and type(safe.model) is type(trusted.model.policy)
    # The same bits as the SB3 model (the target is 1e-6; it is SB3's own module and ops).
    np.testing.assert_array_equal(safe.act(OBS), want)
    # The run directory (model.zip and the safe files together) loads the safe files.
    assert not load_policy(src).pickled and not load_policy(src / rundir.MODEL).pickled


def test_shipped_policies_act_as_their_pickled_files_did():
    """The actions the shipped model.zip + vecnormalize.pkl gave before the conversion
    (tests/shipped_policy_actions.json, computed from them with SB3 itself)."""
    expected = json.loads(EXPECTED.read_text())["policies"]
    assert sorted(expected) == sorted(shipped_policies("v0")) == ["full-range", "ppo", "robust"]
    for name, d in expected.items():
        got = load_policy(PRETRAINED_DIR / "v0" / name).act(np.array(d["obs"], np.float32))
        np.testing.assert_allclose(
            got, np.array(d["actions"], np.float32), rtol=0, atol=1e-6, err_msg=name
        )


def test_a_policy_acts_on_one_torch_thread_whatever_the_caller_set():
    """``act`` runs the network on one thread (fast on small batches, and the same bits on
    any core count) and gives the caller's thread count back."""
    policy = load_policy(PRETRAINED_DIR / "full-range")
    obs = np.zeros((3, policy.obs_size), np.float32)
    obs[:, 0] = (0.1, -0.1, 0.2)
    one = policy.act(obs)
    torch.set_num_threads(2)
    seen = []
    real = policy.model.predict
    policy.model.predict = lambda *a, **k: (seen.append(torch.get_num_threads()), real(*a, **k))[1]
    np.testing.assert_array_equal(policy.act(obs), one)
    assert seen == [1] and torch.get_num_threads() == 2


# --------------------------------------------------------------------------- no pickles
_UNPICKLED = []


def _audit(event, args):
    if event == "pickle.find_class" and _UNPICKLED and _UNPICKLED[0] == "watching":
        _UNPICKLED.append(args)


sys.addaudithook(_audit)


def test_no_shipped_policy_is_a_pickle_and_loading_one_unpickles_nothing(monkeypatch):
    import cloudpickle

    shipped = {
        **{f"v0/{k}": v for k, v in shipped_policies("v0").items()},
        **{f"road/{k}": v for k, v in shipped_policies("road").items()},
        **shipped_policies(),
    }
    assert "road/full-range" in shipped
    for d in shipped.values():
        assert sorted(p.name for p in d.iterdir()) == sorted((*rundir.SAFE_FILES, rundir.META))
        for f in (rundir.POLICY_WEIGHTS, rundir.NORMALIZE):
            with np.load(d / f, allow_pickle=False) as z:
                assert all(z[k].dtype.kind in "fb" for k in z.files), (d, f)

    def refuse(*a, **k):
        raise AssertionError("unpickling while loading a shipped policy")

    class NoUnpickler:
        def __init__(self, *a, **k):
            refuse()

    for mod in (pickle, cloudpickle):
        monkeypatch.setattr(mod, "load", refuse)
        monkeypatch.setattr(mod, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", NoUnpickler)
    monkeypatch.setattr(torch, "load", refuse)
    _UNPICKLED[:] = ["watching"]
    try:
        for _name, d in shipped.items():
            pol = load_policy(d)
            assert not pol.pickled and pol.vec_normalize is not None
            obs = np.zeros((5, pol.obs_size), np.float32)
            obs[:, : OBS.shape[1]] = OBS[:5, : pol.obs_size]
            assert pol.act(obs).shape == (5, 2)
    finally:
        seen, _UNPICKLED[:] = _UNPICKLED[1:], []
    assert seen == []  # not one global resolved by any unpickler


# --------------------------------------------------------------------------- refusals
class _Plant:
    """Unpickled, it opens (creates) a file: a stand-in for any code a pickle can run."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _planted_run(d: Path) -> tuple[Path, Path, Path]:
    """A run directory whose vecnormalize.pkl and model.zip (its "data" member, the way SB3
    stores objects: base64 of a cloudpickle) would each create a marker file if loaded."""
    d.mkdir(parents=True)
    stats_marker, model_marker = d.parent / "stats_ran", d.parent / "model_ran"
    (d / rundir.STATS).write_bytes(pickle.dumps(_Plant(stats_marker)))
    payload = base64.b64encode(pickle.dumps(_Plant(model_marker))).decode()
    data = {
        "policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload},
        "observation_space": {
            ":type:": "<class 'gymnasium.spaces.box.Box'>",
            ":serialized:": payload,
        },
    }
    with zipfile.ZipFile(d / rundir.MODEL, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.9.2")
    for sub in (rundir.checkpoint_model(d, 100), rundir.best_model(d)):
        sub.parent.mkdir(exist_ok=True)
        shutil.copy(d / rundir.MODEL, sub)
        shutil.copy(d / rundir.STATS, rundir.stats_for(sub))
    return d, stats_marker, model_marker


def test_a_planted_pickle_is_refused_with_the_reason_and_runs_nothing(tmp_path, capsys):
    from cpa_gym_agents.selection.heldout import main as heldout_main

    run, stats_marker, model_marker = _planted_run(tmp_path / "planted")
    for path in (
        run,
        run / rundir.MODEL,
        run / "model",
        rundir.checkpoint_model(run, 100),
        rundir.best_model(run),
    ):
        for normalize in (True, False):
            with pytest.raises(PickleRefusedError) as e:
                load_policy(path, normalize=normalize)
            msg = str(e.value)
            for words in (
                "is a pickle",
                "runs whatever code it holds",
                "python -m cpa_gym_agents export",
                "trust_pickle=True",
                "--trust-pickle",
            ):
                assert words in msg, (words, msg)
            assert isinstance(e.value, ValueError)
    assert "--out DIR" in str(
        pytest.raises(PickleRefusedError, load_policy, rundir.best_model(run)).value
    )
    with pytest.raises(SystemExit):
        heldout_main(["--policy", str(run), "-n", "1", "--no-progress"])
    assert "is a pickle" in capsys.readouterr().err
    assert not stats_marker.exists() and not model_marker.exists()

    # Not vacuous: these files do run code once trusted (and then fail to be a policy).
    with pytest.raises(ValueError):
        load_policy(run, trust_pickle=True)
    assert model_marker.exists()
    pickle.loads((run / rundir.STATS).read_bytes())
    assert stats_marker.exists()
    with pytest.raises(TypeError, match="trust_pickle"):
        load_policy(run, trust_pickle="yes")


def test_a_pickle_planted_in_the_safe_files_is_refused_by_numpy(ppo_run, tmp_path):
    marker = tmp_path / "ran"
    for f in (rundir.POLICY_WEIGHTS, rundir.NORMALIZE):
        src = tmp_path / f"run-{f}"
        shutil.copytree(ppo_run[0], src)
        export_policy(src, check=0)
        safe = _safe_copy(src, tmp_path / f"safe-{f}")
        with np.load(safe / f, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        key = sorted(arrays)[0]
        arrays[key] = np.array([_Plant(marker)], dtype=object)  # numpy pickles this one
        with open(safe / f, "wb") as fh:
            np.savez(fh, **arrays)
        with pytest.raises(ValueError, match="allow_pickle"):
            load_policy(safe)
        assert not marker.exists()


def test_sb3_files_load_only_when_trusted_and_say_how_to_convert(ppo_run, tmp_path):
    run, want, _ = ppo_run
    lone = tmp_path / "lone"
    lone.mkdir()
    for f in (rundir.MODEL, rundir.STATS, rundir.META):
        shutil.copy(run / f, lone / f)
    with pytest.raises(PickleRefusedError, match=f"python -m cpa_gym_agents export {lone}`"):
        load_policy(lone)
    pol = load_policy(lone, trust_pickle=True)
    assert pol.pickled and pol.env_id == ENV
    np.testing.assert_array_equal(pol.act(OBS), want)
    # The command the message gives converts it; afterwards it loads untrusted.
    assert export_main([str(lone)]) == 0
    np.testing.assert_array_equal(load_policy(lone).act(OBS), want)


# --------------------------------------------------------------------------- the CLI, errors
def test_the_export_cli_and_its_refusals(ppo_run, tmp_path, capsys):
    run, want, _ = ppo_run
    src = tmp_path / "run"
    shutil.copytree(run, src)
    ck = rundir.checkpoint_model(src, 64)
    ck.parent.mkdir()
    shutil.copy(src / rundir.MODEL, ck)
    shutil.copy(src / rundir.STATS, rundir.stats_for(ck))
    with pytest.raises(SystemExit):
        export_main([str(ck)])  # where would it go?
    assert "--out" in capsys.readouterr().err
    out = tmp_path / "shipped" / "mine"
    assert export_main([str(ck), "--out", str(out)]) == 0
    assert "largest difference 0" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted((*rundir.SAFE_FILES, rundir.META))
    np.testing.assert_array_equal(load_policy(out).act(OBS), want)
    assert json.loads((out / rundir.POLICY_JSON).read_text())["source"]["model"] == str(ck)
    for bad in (
        [str(ROOT / "README.md"), "--out", str(tmp_path / "x")],
        [str(tmp_path / "nothing")],
        [str(src), "--check", "-1"],
    ):
        with pytest.raises(SystemExit) as e:
            export_main(bad)
        assert e.value.code == 2
    capsys.readouterr()
    # A network the safe format cannot describe is refused, with the reason.
    m = PPO(
        "MlpPolicy",
        make_sb3_env(ENV, 1, 0, {}),
        device="cpu",
        policy_kwargs=dict(activation_fn=torch.nn.Hardswish),
    )
    with pytest.raises(ValueError, match="activation_fn"):
        policy_spec(m)


def test_a_stale_export_is_an_error_not_the_older_policy(ppo_run, tmp_path):
    src = tmp_path / "run"
    shutil.copytree(ppo_run[0], src)
    export_policy(src, check=0)
    other, _ = _save_sb3_run(tmp_path / "other", "ppo")
    shutil.copy(tmp_path / "other" / rundir.MODEL, src / rundir.MODEL)  # a rerun's model
    with pytest.raises(
        ValueError, match="exported from another model.zip.*python -m cpa_gym_agents export"
    ):
        load_policy(src)
    export_policy(src)
    assert not load_policy(src).pickled


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda s: s.update(format="something else"), "not a cpa_gym_agents.policy file"),
        (lambda s: s.update(algo="a2c"), "unknown algorithm"),
        (lambda s: s.update(policy_class="CnnPolicy"), "policy_class must be 'MlpPolicy'"),
        (lambda s: s["policy_kwargs"].update(activation_fn="Exec"), "activation_fn 'Exec'"),
        (lambda s: s["policy_kwargs"].update(net_arch=[16]), "does not hold the tensors"),
        (lambda s: s["policy_kwargs"].update(no_such_keyword=1), "rejects the policy_kwargs"),
        (
            lambda s: s["observation_space"].update(shape=[5], low=[0] * 5, high=[1] * 5),
            "the network needs",
        ),
    ],
)
def test_a_damaged_policy_json_is_refused_with_the_reason(ppo_run, tmp_path, damage, match):
    src = tmp_path / "run"
    shutil.copytree(ppo_run[0], src)
    export_policy(src, check=0)
    safe = _safe_copy(src, tmp_path / "safe")
    spec = json.loads((safe / rundir.POLICY_JSON).read_text())
    damage(spec)
    (safe / rundir.POLICY_JSON).write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=match):
        load_policy(safe)


def test_observation_widths_of_every_task():
    """8 balance numbers, 9 with a heading error; each + the bicycle's 5 with
    observe_params. Anything else is not a CPA bicycle policy."""
    from gymnasium import spaces

    def fake(n):
        class M:
            observation_space = spaces.Box(-1, 1, (n,), np.float32)
            action_space = spaces.Box(-1, 1, (2,), np.float32)

        return M

    for n, observe in ((8, False), (9, False), (13, True), (14, True)):
        assert _observation_of(fake(n), "m", {}) == (
            1,
            n,
            {"observe_params": True} if observe else {},
        )
    assert _observation_of(fake(27), "m", {"hyperparams": {"frame_stack": 3}})[:2] == (3, 9)
    for n in (7, 10, 12, 15):
        with pytest.raises(ValueError, match="not the CPA bicycle tasks"):
            _observation_of(fake(n), "m", {})


def test_train_py_export_flag_is_validated_before_anything_is_written(tmp_path, capsys):
    from cpa_gym_agents.training.train import parse_args

    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("the user's")
    for export, words in (
        (full, "already holds files"),
        (full / "notes.txt", "not a directory"),
        (tmp_path / "run" / "sub", "inside, the run directory"),
    ):
        with pytest.raises(SystemExit):
            parse_args(["--out", str(tmp_path / "run"), "--export", str(export)])
        assert words in capsys.readouterr().err
    plan = parse_args(["--out", str(tmp_path / "run"), "--export", str(full), "--overwrite"])
    assert plan.export == full
    assert not (tmp_path / "run").exists()
