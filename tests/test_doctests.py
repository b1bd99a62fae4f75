"""The examples in the docstrings run, and print what they say (doctest), in every module of
cpa_gym and of the agents except the generated kernels."""

import doctest
import importlib
import pkgutil

import pytest

# Written by cpa_gym/model/derive.py; their docstrings hold no examples.
GENERATED = {"cpa_gym.model._kernel", "cpa_gym.model._kernel_lanes", "cpa_gym.model._kernel_casadi"}


def _modules(package: str) -> list[str]:
    pkg = importlib.import_module(package)
    names = [package] + [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]
    return [n for n in names if n not in GENERATED]


MODULES = _modules("cpa_gym") + _modules("cpa_gym_agents")


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    if name.startswith("cpa_gym_agents"):
        pytest.importorskip("stable_baselines3")
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    report = []
    for test in finder.find(module, name):
        runner.run(test, out=report.append)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, "".join(report)


def test_the_examples_are_there():
    """The modules this file is for do hold examples (so the tests above check something)."""
    finder = doctest.DocTestFinder(exclude_empty=True)
    n = sum(
        len(t.examples)
        for name in ("cpa_gym.checks", "cpa_gym.envs.bicycle")
        for t in finder.find(importlib.import_module(name), name)
    )
    assert n >= 5, n
