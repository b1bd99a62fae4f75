import os
import shutil
import tempfile

# Headless pygame for the rendering tests (the human-mode test opens a dummy window).
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# SB3's default logger for verbose=0 makes an empty SB3-<date> directory in the temporary
# directory at every learn() call; the tests' models share one, removed at the end.
_SB3_LOGDIR = tempfile.mkdtemp(prefix="cpa-gym-tests-sb3-")
os.environ.setdefault("SB3_LOGDIR", _SB3_LOGDIR)


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_SB3_LOGDIR, ignore_errors=True)


def _minutes(item) -> float:
    """The run time a slow test states (``@pytest.mark.slow(minutes=...)``; 1 if it does
    not say, 0 for a test not marked slow)."""
    mark = item.get_closest_marker("slow")
    return 0.0 if mark is None else float(mark.kwargs.get("minutes", 1.0))


def pytest_collection_modifyitems(session, config, items):
    """The longest tests first, then the rest in their order: with several workers
    (pytest-xdist) a long test started last would run on alone."""
    items.sort(key=lambda item: -_minutes(item))
