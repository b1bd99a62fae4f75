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
