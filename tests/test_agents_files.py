"""Every model file train.py writes loads back with its own VecNormalize statistics, and a
policy without statistics is an error unless asked for raw. The final model
is also written in the safe format (and with --export, into a folder of its own), which
loads without trust_pickle; the SB3 pickles load only with it."""

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from cpa_gym_agents import rundir  # noqa: E402
from cpa_gym_agents.policies.loading import PickleRefusedError, load_policy  # noqa: E402
from cpa_gym_agents.tasks import make_vec_env  # noqa: E402
from cpa_gym_agents.training.train import parse_args, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY_PPO = json.dumps({"n_steps": 64, "batch_size": 64, "n_epochs": 2})


def _probe_obs():
    """Observations of a few states along random-action episodes: off the training mean,
    so that normalising with the wrong statistics changes the actions."""
    venv = make_vec_env("CPABicycle-v0", 8)
    obs, _ = venv.reset(seed=123)
    rng = np.random.default_rng(0)
    rows = [obs]
    for _ in range(20):
        obs, *_ = venv.step(rng.uniform(-1, 1, (8, 2)).astype(np.float32))
        rows.append(obs)
    return np.concatenate(rows)


OBS = _probe_obs()


def _in_memory_actions(model, vec_normalize):
    return model.predict(vec_normalize.normalize_obs(OBS), deterministic=True)[0]


class _RecordWhatWasSaved(BaseCallback):
    """Runs after train.py's own callbacks: whenever a model file has just been (re)written,
    remember the actions the in-memory model and VecNormalize give at that moment."""

    def __init__(self, run):
        super().__init__()
        self.run, self.seen, self.expected = Path(run), {}, {}

    def _on_step(self):
        for f in [*self.run.glob("checkpoints/*.zip"), rundir.best_model(self.run)]:
            if f.exists():
                st = f.stat()
                if self.seen.get(f) != (st.st_ino, st.st_mtime_ns):
                    self.seen[f] = (st.st_ino, st.st_mtime_ns)
                    self.expected[f] = _in_memory_actions(
                        self.model, self.model.get_vec_normalize_env()
                    )
        return True


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("roundtrip") / "run"
    plan = parse_args(
        [
            "--env",
            "CPABicycle-v0",
            "--timesteps",
            "1024",
            "--n-envs",
            "4",
            "--checkpoint-every",
            "256",
            "--eval-episodes",
            "0",
            "--no-progress",
            "--hyperparams",
            TINY_PPO,
            "--out",
            str(out),
            "--export",
            str(out.parent / "shipped"),
        ]
    )
    rec = _RecordWhatWasSaved(out)
    scratch = tmp_path_factory.mktemp("tempdir")
    with pytest.MonkeyPatch.context() as mp:  # where SB3's default logger would write
        mp.delenv("SB3_LOGDIR", raising=False)
        mp.setattr(tempfile, "tempdir", str(scratch))
        model, venv, _ = train(plan, callback=rec)
    rec.expected[out / rundir.MODEL] = _in_memory_actions(model, venv)
    return out, rec.expected, scratch


def test_training_leaves_no_sb3_log_directory_in_the_temporary_directory(
    run, monkeypatch, tmp_path
):
    assert list(run[2].glob("SB3-*")) == []
    # Not vacuous: SB3's own logger for verbose=0 would have made a directory there.
    from stable_baselines3.common.utils import configure_logger

    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    configure_logger(verbose=0)
    assert len(list(tmp_path.glob("SB3-*"))) == 1


def test_every_kind_of_file_train_writes_loads_with_its_statistics(run):
    out, expected, _ = run
    kinds = {"final": out / rundir.MODEL, "best": rundir.best_model(out)}
    kinds.update({f"checkpoint {s}": rundir.checkpoint_model(out, s) for s in (256, 512, 1024)})
    assert set(kinds.values()) <= set(expected), sorted(map(str, expected))
    for kind, f in kinds.items():
        assert rundir.stats_for(f).is_file(), kind
        got = load_policy(f, trust_pickle=True).act(OBS)
        np.testing.assert_array_equal(got, np.clip(expected[f], -1, 1), err_msg=kind)
        if kind != "final":  # pickles only: refused unless trusted
            with pytest.raises(PickleRefusedError, match="trust_pickle=True"):
                load_policy(f)
    # The final model in the safe format, beside model.zip and in --export's folder: the
    # same actions, and what the run directory (or its model.zip) loads without trust.
    shipped = out.parent / "shipped"
    assert sorted(p.name for p in shipped.iterdir()) == sorted((*rundir.SAFE_FILES, rundir.META))
    for f in (out, out / rundir.MODEL, shipped):
        pol = load_policy(f)
        assert not pol.pickled
        np.testing.assert_array_equal(
            pol.act(OBS), np.clip(expected[kinds["final"]], -1, 1), err_msg=str(f)
        )
    # The run directory and a model path without ".zip" name the same files.
    np.testing.assert_array_equal(load_policy(out).act(OBS), load_policy(out / "model").act(OBS))
    # Not vacuous: the statistics change the actions, and the files differ from each other.
    raw = load_policy(out, normalize=False).act(OBS)
    assert not np.array_equal(raw, load_policy(out).act(OBS))
    assert not np.array_equal(expected[kinds["final"]], expected[kinds["checkpoint 256"]])


def test_a_policy_without_its_statistics_is_an_error_unless_loaded_raw(run, tmp_path):
    out, _, _ = run
    for src in (out / rundir.MODEL, rundir.checkpoint_model(out, 512), rundir.best_model(out)):
        d = tmp_path / src.parent.name
        d.mkdir(exist_ok=True)
        lone = d / src.name
        shutil.copy(src, lone)  # the model without its statistics
        with pytest.raises(FileNotFoundError, match="normalize=False"):
            load_policy(lone, trust_pickle=True)
        assert load_policy(lone, normalize=False, trust_pickle=True).vec_normalize is None
    with pytest.raises(TypeError, match="normalize"):
        load_policy(out, normalize="yes")


def test_a_path_that_is_not_a_model_says_so(tmp_path):
    with pytest.raises(ValueError, match=r"README\.md is not an SB3 model file"):
        load_policy(ROOT / "README.md")
    with pytest.raises(FileNotFoundError, match="no policy at .*nothing.*shipped policies"):
        load_policy(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="without a policy.json or a model.zip"):
        load_policy(tmp_path)
    with pytest.raises(TypeError, match="path"):
        load_policy(3)


def test_run_directory_names_have_one_definition(tmp_path):
    ck = rundir.checkpoint_model(tmp_path, 4096)
    assert ck == tmp_path / "checkpoints" / "ckpt_4096_steps.zip"  # SB3's names
    assert rundir.stats_for(ck) == tmp_path / "checkpoints" / "ckpt_vecnormalize_4096_steps.pkl"
    assert rundir.checkpoint_steps(ck) == 4096 and rundir.checkpoint_steps("model.zip") is None
    assert rundir.stats_for(tmp_path / "model.zip") == tmp_path / "vecnormalize.pkl"
    assert (
        rundir.stats_for(rundir.best_model(tmp_path))
        == tmp_path / "eval" / "best_model_vecnormalize.pkl"
    )
    for f in (ck, rundir.best_model(tmp_path), tmp_path / "model.zip"):
        assert rundir.run_dir_of(f) == tmp_path
    # latest_checkpoint skips a zip whose statistics were never written (killed mid-save).
    for steps, with_stats in ((100, True), (300, True), (500, False)):
        z = rundir.checkpoint_model(tmp_path, steps)
        z.parent.mkdir(exist_ok=True)
        z.write_bytes(b"")
        if with_stats:
            rundir.stats_for(z).write_bytes(b"")
    assert rundir.latest_checkpoint(tmp_path) == rundir.checkpoint_model(tmp_path, 300)
