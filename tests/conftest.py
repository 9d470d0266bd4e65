import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import REPO, Group  # noqa: E402

PROCESS_DIR = Path(__file__).resolve().parent / "process"


def pytest_collection_modifyitems(config, items):
    """Every test under tests/process starts processes: marked ``process`` (``-m "not process"``
    runs the unit tests alone)."""
    for item in items:
        if PROCESS_DIR in Path(str(item.path)).resolve().parents:
            item.add_marker(pytest.mark.process)


def pytest_terminal_summary(terminalreporter):
    """The figures tests report with ``record_property("figure", text)``, printed after the run so
    that CI's log shows them though pytest captures the tests' output."""
    reports = [r for key in ("passed", "failed") for r in terminalreporter.stats.get(key, [])]
    figures = [v for r in reports for k, v in getattr(r, "user_properties", ()) if k == "figure"]
    if figures:
        terminalreporter.section("figures")
        for f in figures:
            terminalreporter.write_line(f)


@pytest.fixture(autouse=True)
def _state_dir(tmp_path, monkeypatch):
    """State a process keeps across restarts (the bridge's e-stop latch) goes to the test's own
    folder, inherited by the processes it starts: never the user's ~/.local/state."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg-state"))


@pytest.fixture
def procs(tmp_path):
    """The test's child processes (lookout.procs.Group, run from the repository root): every one
    it started is killed, whole process group, at teardown."""
    with Group(tmp_path / "proc-logs", cwd=REPO) as group:
        yield group


@pytest.fixture
def router(procs):
    """A Zenoh router (lookout router) on a port the kernel picks; yields its endpoint once it listens."""
    from lookout.procs import start_router

    return start_router(procs, timeout_s=20)[1]
