"""Running policies on the tasks: batches of episodes from chosen starts (``episodes``),
their summaries (``metrics``) and the path courses' episodes (``paths``).

Imports from: the package root's foundation and ``policies``."""
