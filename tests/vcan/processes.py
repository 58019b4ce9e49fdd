"""Child processes for the vcan tier, with guaranteed cleanup.

The process-level tests (the controller and the simulated plant as separate processes on vcan0,
one of them killed mid-run) start their programs through :class:`ProcessGroup`, usually via the
``processes`` fixture in ``conftest.py``: every child runs in its own session, so a test that fails
or is interrupted still leaves no process behind, and killing one "mid-run" is ``kill()``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

#: How long a child gets to exit after SIGTERM before SIGKILL (generous: TCG guests are slow).
TERM_GRACE_S = 10.0


class ProcessGroup:
    """Starts child processes and stops every one of them in :meth:`stop_all`."""

    def __init__(self, cwd: Path) -> None:
        self._cwd = cwd
        self._children: list[subprocess.Popen[str]] = []

    def start(
        self,
        argv: Sequence[str],
        *,
        env: Mapping[str, str] | None = None,
        capture: bool = True,
        stderr_path: Path | None = None,
    ) -> subprocess.Popen[str]:
        """Start ``argv`` in its own session; stdout and stderr are captured as text by default.

        ``env`` entries are added to this process's environment. With ``stderr_path``, stderr
        goes to that file instead (a long-running child's log neither blocks on a full pipe nor
        is lost when the child is killed; a test can show its tail when it fails).
        """
        child_env = dict(os.environ)
        if env is not None:
            child_env.update(env)
        out = subprocess.PIPE if capture else None
        with contextlib.ExitStack() as files:
            err: int | IO[str] | None = out
            if stderr_path is not None:
                err = files.enter_context(stderr_path.open("a", encoding="utf-8"))
            proc = subprocess.Popen(
                list(argv),
                cwd=self._cwd,
                env=child_env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                text=True,
                start_new_session=True,
            )
        self._children.append(proc)
        return proc

    def start_python(
        self, code: str, *args: str, env: Mapping[str, str] | None = None
    ) -> subprocess.Popen[str]:
        """Start ``python -c code args...`` with this interpreter (the same virtualenv)."""
        return self.start([sys.executable, "-c", code, *args], env=env)

    @staticmethod
    def kill(proc: subprocess.Popen[str], sig: int = signal.SIGKILL) -> None:
        """Kill ``proc`` and everything in its session, as a crash would (default SIGKILL)."""
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)

    def stop_all(self) -> None:
        """SIGTERM every child still running, SIGKILL it after :data:`TERM_GRACE_S`, reap all."""
        for proc in self._children:
            self.kill(proc, signal.SIGTERM)
        for proc in self._children:
            try:
                proc.communicate(timeout=TERM_GRACE_S)
            except subprocess.TimeoutExpired:
                self.kill(proc, signal.SIGKILL)
                proc.communicate()
        self._children.clear()
