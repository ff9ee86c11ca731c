"""Session set-up: the course site is built in a background process while the other tests run.

The site tests (``tests/test_site.py``) need the site built once, and building it executes every
lesson (two to three minutes here, nearly all of it in one kernel process at a time). When the
collected tests include a site test, the build is started as soon as collection ends, so it
overlaps the rest of the suite on a multi-core machine; the ``site`` fixture then waits for it
and fails with the build's last output lines when it failed. ``PMPC_SITE_BACKGROUND=0`` builds
in the fixture instead (in the foreground, as before). ``PMPC_SITE_CACHE`` (a folder) is the
build's cache either way.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Longest wait for the background build [s] (the cells have their own timeout, 180 s each).
SITE_BUILD_TIMEOUT = 1800
_BUILD: dict = {}
_SCRIPT = (
    "import sys\n"
    "from pmpc_edu.site import build_site\n"
    "build_site(sys.argv[1], source=sys.argv[2], cache=sys.argv[3], quiet=True)\n"
)


def _wants_site(items) -> bool:
    return any(item.path.name == "test_site.py" and "site" in getattr(item, "fixturenames", ())
               for item in items)


def pytest_collection_finish(session):
    if (session.config.option.collectonly or os.environ.get("PMPC_SITE_BACKGROUND") == "0"
            or importlib.util.find_spec("sphinx") is None or not _wants_site(session.items)):
        return  # no build, or the fixture builds (or skips) in the foreground
    tmp = Path(tempfile.mkdtemp(prefix="pmpc-site-"))
    # (the build runs in the temporary folder: a relative cache is taken from here, as the
    # foreground build in the fixture takes it)
    cache = os.path.abspath(os.environ.get("PMPC_SITE_CACHE") or str(tmp / "cache"))
    log = open(tmp / "build.log", "w")  # noqa: SIM115 - closed when the build is collected
    proc = subprocess.Popen([sys.executable, "-c", _SCRIPT, str(tmp / "out"), str(ROOT), cache],
                            stdout=log, stderr=subprocess.STDOUT, cwd=tmp)
    _BUILD.update(proc=proc, tmp=tmp, log=log)


def pytest_sessionfinish(session, exitstatus):
    proc = _BUILD.pop("proc", None)
    if proc is None:
        return
    if proc.poll() is None:  # the session ended (-x, Ctrl-C, deselection) before it was used
        proc.kill()
        proc.wait()
    _BUILD.pop("log").close()
    shutil.rmtree(_BUILD.pop("tmp"), ignore_errors=True)


@pytest.fixture(scope="session")
def background_site():
    """A function returning the background build's output folder (waits for it), or None."""
    if "proc" not in _BUILD:
        return None

    def wait() -> Path:
        proc = _BUILD["proc"]
        try:
            rc = proc.wait(timeout=SITE_BUILD_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"the site build took more than {SITE_BUILD_TIMEOUT} s")
        _BUILD["log"].flush()
        if rc != 0:
            tail = (_BUILD["tmp"] / "build.log").read_text().splitlines()[-40:]
            pytest.fail(f"the site build failed (exit {rc}):\n" + "\n".join(tail))
        return _BUILD["tmp"] / "out"

    return wait
