"""The documentation: the site builds with ``mkdocs build --strict`` (broken links, missing
pages and docstring errors fail it), and the Python blocks of the README and the Quickstart
run as they stand from the repository root."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("page", ["README.md", "docs/quickstart.md"])
def test_python_blocks_run_from_the_repository_root(page, tmp_path):
    blocks = _python_blocks(ROOT / page)
    assert blocks, f"{page} has no python block"
    for code in blocks:
        r = subprocess.run(
            [sys.executable, "-c", code],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "MPLBACKEND": "Agg"},
        )
        assert r.returncode == 0, f"{page}:\n{code}\n{r.stderr[-2000:]}"


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    for env_id in ("CPABicycle-v1", "CPABicycleFullRange-v1", "CPABicycle-v0"):
        page = (tmp_path / "site" / "tasks" / env_id / "index.html").read_text()
        assert "Version History" in page and "heading_error" in page
