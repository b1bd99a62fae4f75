"""The code base is clean under ruff (the rules of pyproject.toml's [tool.ruff]) and keeps its
functions short: CI runs the README's test command only, so the linters run as tests."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_FUNCTION_LINES = 60
# Written by cpa_gym/model/derive.py; the generator, not these files, is the code.
GENERATED = {
    "cpa_gym/model/_kernel.py",
    "cpa_gym/model/_kernel_lanes.py",
    "cpa_gym/model/_kernel_casadi.py",
}


def _sources():
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return [f for f in out.stdout.split() if f not in GENERATED]


def test_ruff_check_is_clean():
    pytest.importorskip("ruff")
    r = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_format_leaves_every_file_as_it_is():
    pytest.importorskip("ruff")
    r = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--check", "--no-cache", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_no_function_is_longer_than_60_lines():
    long = []
    for f in _sources():
        for node in ast.walk(ast.parse((ROOT / f).read_text(), f)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{f}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "functions over 60 lines:\n" + "\n".join(long)
