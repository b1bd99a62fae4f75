"""mkdocs hook: one page per registered task, generated from the environment's docstring
(as Gymnasium generates its environment pages), so the pages cannot drift from the code."""

from __future__ import annotations

from mkdocs.structure.files import File


def _task_page(env_id: str) -> str:
    import gymnasium as gym

    import cpa_gym  # noqa: F401  (registration)
    from cpa_gym.envs import TASKS, CPABicycleEnv

    spec = gym.spec(env_id)
    doc = CPABicycleEnv.__doc__ or ""
    lines = doc.split("\n")
    indent = min(len(x) - len(x.lstrip()) for x in lines if x.strip())
    body = "\n".join(x[indent:] for x in lines).strip()
    kw = TASKS[env_id]
    kws = "\n".join(f"| `{k}` | `{v!r}` |" for k, v in kw.items()) or "| (none) | |"
    return (f"# {env_id}\n\n```python\nimport gymnasium as gym, cpa_gym\n"
            f"env = gym.make(\"{env_id}\")\n```\n\n"
            f"Registered keywords on top of the defaults below (reward threshold "
            f"{spec.reward_threshold:g}):\n\n| keyword | value |\n|---|---|\n{kws}\n\n"
            f"The environment class is the same for every task; its documentation "
            f"follows.\n\n" + body + "\n")


def on_files(files, config):
    """Add the generated task pages to the site."""
    from cpa_gym.envs import ENV_IDS

    for env_id in ENV_IDS:
        files.append(File.generated(config, f"tasks/{env_id}.md", content=_task_page(env_id)))
    return files
