"""The public API carries type hints, and they hold: every public function and method of
``cpa_gym``, ``cpa_gym.envs``, ``cpa_gym.envs.sb3`` and ``cpa_gym_agents`` annotates its
parameters and result, and mypy (pinned in the dev extra; the files and settings are
pyproject.toml's [tool.mypy]) finds no error in the modules that define them."""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PUBLIC = ("cpa_gym", "cpa_gym.envs", "cpa_gym.envs.sb3", "cpa_gym_agents")


def _unannotated(qualname: str, fn, method: bool) -> list[str]:
    params = [
        p
        for p in inspect.signature(fn).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]
    if method and params and params[0].name in ("self", "cls"):
        params = params[1:]
    ann = fn.__annotations__
    out = [f"{qualname}({p.name})" for p in params if p.name not in ann]
    if "return" not in ann and fn.__name__ != "__init__":
        out.append(f"{qualname} -> ?")
    return out


def _public_callables(module: str):
    mod = importlib.import_module(module)
    for name in mod.__all__:
        obj = getattr(mod, name)
        if inspect.isfunction(obj):
            yield f"{module}.{name}", obj, False
        elif inspect.isclass(obj):
            for k, v in vars(obj).items():
                if k.startswith("_") and k != "__init__":
                    continue
                fn = v.fget if isinstance(v, property) else getattr(v, "__func__", v)
                if inspect.isfunction(fn):
                    yield f"{module}.{name}.{k}", fn, not isinstance(v, staticmethod)


def test_the_public_api_is_annotated():
    pytest.importorskip("stable_baselines3")
    missing = [
        m
        for module in PUBLIC
        for q, fn, method in _public_callables(module)
        for m in _unannotated(q, fn, method)
    ]
    assert not missing, "public callables without type hints:\n" + "\n".join(missing)


def test_the_check_sees_a_missing_hint():
    def f(a: int, b) -> int:
        return a

    def g(a: int) -> None:
        pass

    assert _unannotated("f", f, False) == ["f(b)"] and _unannotated("g", g, False) == []


def test_mypy_finds_no_error_in_the_public_api():
    pytest.importorskip("mypy")
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-incremental"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
