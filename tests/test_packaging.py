"""The wheel: a non-editable install holds the shipped policy, the configs
and the training entry point, under cpa_gym_agents (never a generic top-level "agents"), and
the shipped policy loads from it and acts exactly as in the repository."""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cpa_gym

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "train.py", "cpa_gym", "agents")
_JUNK = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built from a copy of the sources (the build never touches the repository)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=_JUNK)
        else:
            shutil.copy(p, src / name)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(tmp / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = (tmp / "dist").glob("cpa_gym-*.whl")
    return whl


def test_wheel_holds_the_shipped_policy_configs_and_entry_points(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = [
        f"pretrained/{p}/{f}"
        for p in ("ppo", "full-range", "robust", "v0/ppo", "v0/full-range", "v0/robust")
        for f in ("policy.json", "policy.npz", "normalize.npz", "meta.json")
    ]
    for f in (
        *shipped,
        "heldout/bicycles.json",
        "pretrained/README.md",
        "configs/ppo.yaml",
        "configs/sac.yaml",
        "configs/td3.yaml",
        "training/train.py",
        "evaluation/evaluate.py",
        "rundir.py",
        "policies/export.py",
        "__main__.py",
    ):
        assert f"cpa_gym_agents/{f}" in names, f
    # No shipped policy is a pickle.
    pickles = [
        n
        for n in names
        if n.startswith("cpa_gym_agents/pretrained/")
        and n.endswith((".zip", ".pkl", ".pt", ".pth"))
    ]
    assert pickles == [], pickles
    top = {n.split("/")[0] for n in names}
    dist_info = f"cpa_gym-{cpa_gym.__version__}.dist-info"
    assert top == {"cpa_gym", "cpa_gym_agents", dist_info}, top  # no "agents"
    # pyproject lists the subpackages by hand: every one of them must be in the wheel.
    for init in (ROOT / "cpa_gym").rglob("__init__.py"):
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} missing: add its package to [tool.setuptools] packages"
    for init in (ROOT / "agents").rglob("__init__.py"):
        rel = "cpa_gym_agents/" + init.relative_to(ROOT / "agents").as_posix()
        assert rel in names, f"{rel} missing: add its package to [tool.setuptools] packages"
    entry = zipfile.ZipFile(wheel).read(f"{dist_info}/entry_points.txt").decode()
    assert "cpa-gym-agents = cpa_gym_agents.__main__:main" in entry
    assert "cpa-gym-train = cpa_gym_agents.training.main:main" in entry
    assert "cpa-gym-evaluate = cpa_gym_agents.evaluation.evaluate:main" in entry


def _pip_install(wheel, site):
    """Install ``wheel`` alone (no dependencies, no index) into the directory ``site``."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def _assert_acts_as_the_repository_policies(got, obs):
    """``got`` (the installed policies' actions on ``obs``) are bit for bit the actions of the
    repository's shipped policies, with one torch thread."""
    # Imported here: the other tests of this module need neither torch nor the agents.
    import torch

    from cpa_gym_agents import load_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the subprocess: the same bits
    try:
        for name in ("ppo", "full-range", "robust"):
            expected = load_policy(ROOT / "agents" / "pretrained" / name).act(obs)
            np.testing.assert_array_equal(np.array(got[name], np.float32), expected)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_installed_wheel_loads_the_shipped_policy_and_runs_its_entry_points(wheel, tmp_path):
    site = tmp_path / "site"
    _pip_install(wheel, site)
    elsewhere = tmp_path / "elsewhere"  # not the repository: nothing found by accident
    elsewhere.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))
    obs = np.linspace(-0.3, 3.0, 5 * 9, dtype=np.float32).reshape(5, 9)  # the -v1 tasks
    code = f"""
import json, numpy as np, torch, cpa_gym, cpa_gym_agents
torch.set_num_threads(1)    # the thread count changes the last bits of a matrix product
from cpa_gym_agents import PRETRAINED_DIR, load_policy, shipped_policies
for m in (cpa_gym, cpa_gym_agents):
    assert m.__file__.startswith({str(site)!r}), m.__file__
assert sorted(shipped_policies()) == ["full-range", "path", "ppo", "realistic", "robust"], (
    shipped_policies()
)
assert sorted(shipped_policies("v0")) == ["full-range", "ppo", "robust"]
assert sorted(shipped_policies("road")) == ["full-range", "path", "robust"]
obs = np.array({obs.tolist()!r}, dtype=np.float32)
out = {{}}
for name in ("ppo", "full-range", "robust"):
    p = load_policy(PRETRAINED_DIR / name)
    assert p.vec_normalize is not None and not p.pickled
    out[name] = p.act(obs).tolist()
print(json.dumps(out))
"""
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=elsewhere,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    _assert_acts_as_the_repository_policies(json.loads(r.stdout), obs)

    for cmd in (
        [sys.executable, "-m", "cpa_gym_agents", "train", "--help"],
        [sys.executable, "-m", "cpa_gym_agents", "evaluate", "--help"],
        [str(site / "bin" / "cpa-gym-train"), "--help"],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=elsewhere, env=env, timeout=600)
        assert r.returncode == 0 and "--env" in r.stdout, (cmd, r.stderr)
