"""The shipped path policy on CPABicyclePath-v0, on episode seeds that neither training
(0.., 1e6.., 2e6..), the look-ahead tuning (7e6..), the checkpoint selection (7.5e6..) nor
the documented tables (8e6..) use: what docs/paths.md says it does, at 10 episodes per
course and speed.

Every target of the issue is asserted. The slalom at 3.5 m/s meets its RMS target with
little margin (docs/paths.md: 0.249 m on the table's 50 episodes, 95 % interval
0.244-0.254 m; 0.244 m on these 10), so a retrained policy may well miss it there.
"""

from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.policies.loading import load_policy  # noqa: E402
from cpa_gym_agents.rollouts.paths import evaluate_paths  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HIDDEN_SEED = 9_800_000
EPISODES = 10
COURSES = ("straight", "circle", "lane-change", "slalom")
#: (course, speeds) where docs/paths.md reports every episode finished: every cell.
FINISHES = {c: (0.56, 0.8, 1.5, 2.5, 3.5) for c in COURSES}
#: (course, speeds) where it reports the RMS lateral target met (0.15 m straight, 0.25 m):
#: every cell.
ON_TARGET = {c: (0.56, 0.8, 1.5, 2.5, 3.5) for c in COURSES}


@pytest.fixture(scope="module")
def results():
    policy = load_policy(ROOT / "agents" / "pretrained" / "path")
    assert policy.env_id == "CPABicyclePath-v0"
    return evaluate_paths(policy, list(FINISHES), (0.56, 0.8, 1.5, 2.5, 3.5), EPISODES, HIDDEN_SEED)


@pytest.mark.slow
def test_path_policy_finishes_where_the_docs_say(results):
    low = {
        (c, v): results[(c, v)].completion
        for c, vs in FINISHES.items()
        for v in vs
        if results[(c, v)].completion < 0.9
    }
    assert not low, f"finished fewer than 9 of {EPISODES}: {low}"


@pytest.mark.slow
def test_path_policy_meets_the_lateral_targets_where_the_docs_say(results):
    over = {}
    for c, vs in ON_TARGET.items():
        lim = 0.15 if c == "straight" else 0.25
        for v in vs:
            rms = float(results[(c, v)].rms_lateral.mean())
            if rms > lim:
                over[(c, v)] = round(rms, 3)
    assert not over, f"mean RMS lateral error above the target: {over}"


#: (course, speeds) where docs/paths.md reports the RMS lateral error at or below path-lqr's.
AT_OR_BELOW_BASELINE = {c: (0.8, 1.5, 2.5, 3.5) for c in COURSES}


@pytest.mark.slow
def test_path_policy_is_at_or_below_the_baseline_where_the_docs_say(results):
    """The baseline ridden on the same episodes (same seeds, so the same starts)."""
    import gymnasium as gym

    from cpa_gym_agents.policies.registry import make_baseline

    probe = gym.make("CPABicyclePath-v0")
    lqr = make_baseline("path-lqr", probe)
    probe.close()
    base = evaluate_paths(
        lqr, list(AT_OR_BELOW_BASELINE), (0.8, 1.5, 2.5, 3.5), EPISODES, HIDDEN_SEED
    )
    above = {}
    for c, vs in AT_OR_BELOW_BASELINE.items():
        for v in vs:
            mine, theirs = (float(r[(c, v)].rms_lateral.mean()) for r in (results, base))
            if mine > theirs:
                above[(c, v)] = (round(mine, 3), round(theirs, 3))
    assert not above, f"RMS lateral error above path-lqr's (policy, baseline): {above}"
