"""Slow external checks started in the background as soon as the suite is collected, so that they
run beside the tests, and collected by the tests that own them.

A check is a command run once per session, whichever process asks first: the suite may run in
several pytest-xdist workers, and they share one folder (:data:`ENV` names it; the controlling
process creates it in :func:`open_session`, and the workers inherit it). :func:`start` claims the
check's name there (an exclusive create, so a start by a second process is a no-op) and launches a
small runner that writes the command's output and, when it ends, its exit status as files of that
folder. The runner does not depend on the process that started it (a worker may end first); it
watches the controlling process instead, and stops the command if that one is gone.
:func:`result` waits for the status file and returns (exit status, output).

A check may name what its result depends on (``key``: the checked files' bytes, the tool's version,
the command): a passing result is then kept in :data:`CACHE` under a hash of that, and a later session
with the same inputs reads it instead of running the tool again, as a compiler cache would. Nothing
else is reused, and the tests parse the output afresh. ``QUADCOPTER_TEST_CACHE=off`` (CI sets it; a
clean clone has no cache anyway) runs every check.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

#: The environment variables that carry the session's folder, and the controlling process's id, to
#: the xdist workers and the runners.
ENV, OWNER = "QUADCOPTER_BACKGROUND_DIR", "QUADCOPTER_BACKGROUND_OWNER"
_LAUNCHED: list[subprocess.Popen] = []  # the runners this process launched (reaped at the end)
#: Passing results of earlier sessions, by check and inputs (git-ignored, like every build product).
CACHE = Path(__file__).resolve().parent.parent / "build" / "test-cache"


def caching() -> bool:
    """False when ``QUADCOPTER_TEST_CACHE=off``: every check runs."""
    return os.environ.get("QUADCOPTER_TEST_CACHE", "on") != "off"


def digest(*parts: str | bytes | Path) -> str:
    """A hash of strings, bytes and files' contents (with their names), for a check's ``key``."""
    h = hashlib.sha256()
    for part in parts:
        data = part.name.encode() + b"\0" + part.read_bytes() if isinstance(part, Path) else part
        h.update(data if isinstance(data, bytes) else data.encode())
        h.update(b"\0")
    return h.hexdigest()[:24]

#: Runs argv[3:] with its output to argv[1], then writes its exit status to argv[2] (atomically: the
#: waiting test reads the status file only once it is complete): 127 and the error if the command
#: cannot start. If the controlling process (OWNER) ends first, the runner stops its command and itself.
_RUNNER = """
import os, signal, subprocess, sys
output, status, owner = sys.argv[1], sys.argv[2], int(os.environ["QUADCOPTER_BACKGROUND_OWNER"])
code = 127
with open(output, "w", encoding="utf-8") as out:
    try:
        process = subprocess.Popen(sys.argv[3:], stdout=out, stderr=subprocess.STDOUT)
        while True:
            try:
                code = process.wait(timeout=1.0)
                break
            except subprocess.TimeoutExpired:
                try:
                    os.kill(owner, 0)
                except ProcessLookupError:  # the session is gone: stop the command and this runner
                    os.killpg(0, signal.SIGKILL)
    except OSError as error:
        out.write(f"the check could not run: {error}\\n")
with open(status + ".tmp", "w", encoding="utf-8") as f:
    f.write(str(code))
os.replace(status + ".tmp", status)
"""


def open_session() -> None:
    """Create the session's folder (the controlling process, before any worker starts)."""
    os.environ[ENV] = tempfile.mkdtemp(prefix="quadcopter-background-")
    os.environ[OWNER] = str(os.getpid())


def folder() -> Path:
    """The session's folder, created by :func:`open_session`."""
    return Path(os.environ[ENV])


def work_dir(name: str) -> Path:
    """A folder of the check ``name``'s own, inside the session's (removed with it)."""
    path = folder() / f"{name}.work"
    path.mkdir(exist_ok=True)
    return path


def _claim(name: str) -> bool:
    """True for the one caller per session that gets to start the check ``name``."""
    try:
        os.close(os.open(folder() / f"{name}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def start(name: str, prepare, key=None) -> None:
    """Launch the check ``name`` unless another process of the session did: ``prepare()``, called
    only by the one that launches it, makes the check's inputs and returns (command, cwd). A failure
    here is written as the check's result, for its test to report. ``key()``, when given, hashes
    everything the result depends on (:func:`digest`): a passing result with that key in
    :data:`CACHE` is the result, without running the check."""
    if not _claim(name):
        return
    base = folder() / name
    if key is not None and caching():
        try:
            stem = f"{name}-{key()}"
        except Exception as error:  # noqa: BLE001  (no key, no cache: the check runs)
            warnings.warn(f"background check {name}: no cache key ({error!r}); running it", stacklevel=2)
        else:
            Path(f"{base}.cache").write_text(stem, encoding="utf-8")
            cached = CACHE / f"{stem}.log"
            if cached.is_file():
                shutil.copyfile(cached, f"{base}.log")
                Path(f"{base}.from-cache").touch()
                Path(f"{base}.status").write_text("0", encoding="utf-8")
                return
    try:
        command, cwd = prepare()
        runner = [sys.executable, "-c", _RUNNER, f"{base}.log", f"{base}.status", *command]
        process = subprocess.Popen(runner, cwd=cwd, start_new_session=True)
    except Exception as error:  # noqa: BLE001  (reported by the check's test, not at collection)
        Path(f"{base}.log").write_text(f"starting the check failed: {error!r}\n", encoding="utf-8")
        Path(f"{base}.status").write_text("-1", encoding="utf-8")
        warnings.warn(f"background check {name} did not start: {error!r}", stacklevel=2)
        return
    _LAUNCHED.append(process)
    (folder() / f"{name}.pid").write_text(str(process.pid), encoding="utf-8")


def _running(pid: int) -> bool:
    """True while process ``pid`` exists and has not ended (a zombie has)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8").rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def result(name: str, timeout: float = 1800.0) -> tuple[int, str]:
    """Wait for the check ``name`` (started by :func:`start` in any process of the session) and
    return (exit status, output)."""
    base = folder() / name
    if not (folder() / f"{name}.claim").exists():
        raise RuntimeError(f"background check {name} was never started")
    deadline = time.monotonic() + timeout
    status, pid_file = Path(f"{base}.status"), folder() / f"{name}.pid"
    while not status.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"background check {name} did not end within {timeout:.0f} s")
        if pid_file.exists() and not _running(int(pid_file.read_text(encoding="utf-8"))) and not status.exists():
            raise RuntimeError(f"background check {name}: its runner ended without a result (killed?)")
        time.sleep(0.5)
    code, output = int(status.read_text(encoding="utf-8")), Path(f"{base}.log").read_text(encoding="utf-8", errors="replace")
    stem = Path(f"{base}.cache")
    if code == 0 and stem.exists() and not Path(f"{base}.from-cache").exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        target = CACHE / f"{stem.read_text(encoding='utf-8')}.log"
        partial = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        partial.write_text(output, encoding="utf-8")
        os.replace(partial, target)
    return code, output


def from_cache(name: str) -> bool:
    """True when the check ``name``'s result of this session came from :data:`CACHE`."""
    return (folder() / f"{name}.from-cache").exists()


def close_session() -> None:
    """End every check still running (the session ends early, or a test did not collect its own),
    then remove the session's folder (the controlling process, at the end of the session)."""
    if ENV not in os.environ:
        return
    for pid_file in folder().glob("*.pid"):
        name = pid_file.name.removesuffix(".pid")
        if not (folder() / f"{name}.status").exists():
            try:
                os.killpg(int(pid_file.read_text(encoding="utf-8")), signal.SIGKILL)
            except (ProcessLookupError, PermissionError, ValueError):
                pass
    for process in _LAUNCHED:
        process.wait()
    time.sleep(0.2)  # the killed commands of other processes' runners: let them go before the folder
    shutil.rmtree(folder(), ignore_errors=True)
    del os.environ[ENV], os.environ[OWNER]
