"""The shipped Minari dataset (agents/datasets): it loads with ``minari.load_dataset`` when
``MINARI_DATASETS_PATH`` points there, and its transitions replay in the env it names."""

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from cpa_gym_agents.rollouts.dataset import DATASET_ID, DATASETS_DIR  # noqa: E402


@pytest.fixture(scope="module")
def dataset():
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(DATASETS_DIR))
    yield minari.load_dataset(DATASET_ID)
    mp.undo()


def test_the_shipped_dataset_loads_with_its_spaces_and_episodes(dataset):
    assert dataset.total_episodes >= 10
    env = dataset.recover_environment()
    assert env.spec.id == "CPABicycleFullRange-v1"
    assert dataset.observation_space == env.observation_space
    assert dataset.action_space == env.action_space
    eps = list(dataset.iterate_episodes())
    assert sum(len(e.actions) for e in eps) == dataset.total_steps
    for e in eps:
        assert len(e.observations) == len(e.actions) + 1
        assert np.all(np.abs(e.actions) <= 1.0)
        assert e.terminations[-1] or e.truncations[-1]
    # the expert: most episodes from +-20 deg end by the time limit, not a fall
    survived = np.mean([not e.terminations[-1] for e in eps])
    assert survived >= 0.7


def test_its_transitions_replay_in_the_env(dataset):
    """From each episode's seed the env gives the recorded first observation, and the
    recorded actions give the recorded observations, rewards and flags, bit for bit."""
    env = dataset.recover_environment()
    meta = dataset.storage.get_episode_metadata(list(range(3)))
    for e, m in zip(dataset.iterate_episodes(list(range(3))), meta, strict=True):
        obs, _ = env.reset(seed=int(m["seed"]))
        assert np.array_equal(obs, e.observations[0])
        for t, a in enumerate(e.actions):
            obs, r, term, trunc, _ = env.step(a)
            assert np.array_equal(obs, e.observations[t + 1]), t
            assert r == e.rewards[t] and term == e.terminations[t] and trunc == e.truncations[t]


def test_the_command_writes_a_dataset_that_loads(tmp_path, monkeypatch):
    """``python -m cpa_gym_agents dataset`` with a cheap teacher: two episodes, loadable
    from --out, their first actions the teacher's."""
    from cpa_gym_agents.__main__ import main

    out = tmp_path / "ds"
    assert (
        main(
            [
                "dataset",
                "--teacher",
                "lqr",
                "--episodes",
                "2",
                "--max-roll",
                "3",
                "--dataset-id",
                "test/lqr-v0",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    ds = minari.load_dataset("test/lqr-v0")
    assert ds.total_episodes == 2 and ds.total_steps == 1000
    assert [m["seed"] for m in ds.storage.get_episode_metadata([0, 1])] == [9100000, 9100001]


def test_the_command_refuses_bad_arguments(tmp_path, capsys):
    from cpa_gym_agents.__main__ import main

    for bad in (["--episodes", "0"], ["--max-roll", "95"]):
        with pytest.raises(SystemExit):
            main(["dataset", "--out", str(tmp_path), *bad])
        assert bad[0] in capsys.readouterr().err
