"""``python -m cpa_gym_agents COMMAND``: every command the dispatcher lists runs its own
``--help``, an unknown command is a clear error, and every command the README and the docs
name is one the dispatcher has."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from cpa_gym_agents.__main__ import COMMANDS, main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_answers_help(command, capsys):
    if command in ("sweep", "rllib-ppo"):
        pytest.importorskip("ray")
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_no_command_lists_them_and_an_unknown_one_is_an_error(capsys):
    assert main([]) == 2 and "commands:" in capsys.readouterr().out
    assert main(["--help"]) == 0
    assert main(["state_ceiling"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'state_ceiling'" in err and "did you mean 'state-ceiling'" in err


def test_the_docs_name_only_commands_the_dispatcher_has():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    named = {
        (p.name, m)
        for p in pages
        for m in re.findall(r"python -m cpa_gym_agents ([\w-]+)", p.read_text())
    }
    assert named, "the docs name no command"
    # COMMAND (upper case) is the placeholder of the generic form.
    unknown = sorted((page, c) for page, c in named if c not in COMMANDS and not c.isupper())
    assert not unknown, unknown
    stale = sorted({p.name for p in pages if re.search(r"python -m agents\.", p.read_text())})
    assert not stale, f"old command names in {stale}"


def test_the_module_runs_as_a_script():
    r = subprocess.run(
        [sys.executable, "-m", "cpa_gym_agents", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "evaluate" in r.stdout
