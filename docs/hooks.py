"""mkdocs hook: one page per registered task, generated from the environment's docstring
(as Gymnasium generates its environment pages), so the pages cannot drift from the code."""

from __future__ import annotations

from mkdocs.structure.files import File


def _task_page(env_id: str) -> str:
    import importlib

    import gymnasium as gym

    import cpa_gym  # noqa: F401  (registration)

    spec = gym.spec(env_id)
    module, name = str(spec.entry_point).split(":")
    cls = getattr(importlib.import_module(module), name)
    doc = cls.__doc__ or ""
    lines = doc.split("\n")
    indent = min(len(x) - len(x.lstrip()) for x in lines if x.strip())
    body = "\n".join(x[indent:] for x in lines).strip()
    kws = "\n".join(f"| `{k}` | `{v!r}` |" for k, v in spec.kwargs.items()) or "| (none) | |"
    threshold = (
        "" if spec.reward_threshold is None else f" (reward threshold {spec.reward_threshold:g})"
    )
    return (
        f"# {env_id}\n\n```python\nimport gymnasium as gym, cpa_gym\n"
        f'env = gym.make("{env_id}")\n```\n\n'
        f"Registered keywords on top of the defaults below{threshold}:\n\n"
        f"| keyword | value |\n|---|---|\n{kws}\n\n"
        f"The environment class is `{module}.{name}`; its documentation follows.\n\n" + body + "\n"
    )


def on_files(files, config):
    """Add the generated task pages to the site."""
    from cpa_gym.envs import ENV_IDS

    for env_id in ENV_IDS:
        files.append(File.generated(config, f"tasks/{env_id}.md", content=_task_page(env_id)))
    return files
