import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# Property-based tests: in CI the examples are derandomised (the same examples every run, so
# a landing never depends on a lucky draw); elsewhere each run draws new ones and explores.
try:
    from hypothesis import settings as _hypothesis_settings
except ImportError:  # the dev extra is not installed: the hypothesis tests are skipped
    pass
else:
    _hypothesis_settings.register_profile("ci", derandomize=True, print_blob=True)
    if os.environ.get("CI") == "true":
        _hypothesis_settings.load_profile("ci")
