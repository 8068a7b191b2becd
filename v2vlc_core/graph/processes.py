"""A group of node processes: started with their logs, watched until ready, stopped for sure.

Every process gets its own session (= its own process group), so a terminal's Ctrl-C reaches the
supervisor only, which then stops every group in order: SIGINT, then SIGTERM, then SIGKILL
(:data:`STOP_STEPS`), then a last SIGKILL to each group for grandchildren. So nothing outlives the
supervisor and every Zenoh session is closed by its own process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .plan import ProcessSpec, ReadyCheck

#: (signal, seconds to wait for every process to exit) in order.
STOP_STEPS = ((signal.SIGINT, 8.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0))


@dataclass
class Proc:
    """A started process: its name, Popen and log file."""

    name: str
    p: subprocess.Popen
    log: Path

    def running(self) -> bool:
        return self.p.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of its log."""
        try:
            return "".join(self.log.read_text().splitlines(True)[-lines:])
        except OSError:
            return ""


class ProcessGroup:
    """The processes of one run; ``pids.json`` (name -> pid) is rewritten at every start."""

    def __init__(self, logs: Path, pids_file: Path, env: Mapping[str, str] | None = None):
        self.logs = Path(logs)
        self.logs.mkdir(parents=True, exist_ok=True)
        self.pids_file = Path(pids_file)
        self.env = dict(os.environ if env is None else env)
        self.procs: list[Proc] = []

    def start(self, spec: ProcessSpec) -> Proc:
        """Start ``spec`` in its ROS domain, stdout and stderr to ``<logs>/<name>.log``."""
        env = dict(self.env)
        env["ROS_DOMAIN_ID"] = str(spec.domain)
        env["PYTHONUNBUFFERED"] = "1"
        log = self.logs / f"{spec.name}.log"
        with open(log, "w") as fh:
            p = subprocess.Popen(spec.command(), env=env, stdout=fh, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        proc = Proc(spec.name, p, log)
        self.procs.append(proc)
        self.pids_file.write_text(json.dumps({pr.name: pr.p.pid for pr in self.procs}))
        return proc

    def first_dead(self) -> Proc | None:
        """The first process that has exited, if any."""
        return next((pr for pr in self.procs if not pr.running()), None)

    def _signal_all(self, sig) -> None:
        for pr in self.procs:
            if pr.running():
                try:
                    os.killpg(pr.p.pid, sig)
                except ProcessLookupError:
                    pass

    def stop_all(self, steps: Iterable = STOP_STEPS, poll_s: float = 0.05) -> dict:
        """Signal every process group by ``steps`` until all exited; returns name -> exit code."""
        for sig, wait_s in steps:
            self._signal_all(sig)
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(pr.running() for pr in self.procs):
                time.sleep(poll_s)
        # also reap anything left in the groups (children of children)
        for pr in self.procs:
            try:
                os.killpg(pr.p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return {pr.name: pr.p.returncode for pr in self.procs}


def wait_ready(group: ProcessGroup, checks: list[ReadyCheck], timeout_s: float,
               say: Callable[[str], None], poll_s: float = 0.1) -> None:
    """Return once every check is satisfied; say what is still awaited whenever that changes.

    Raises RuntimeError when a process exits meanwhile (with its log's tail) or after
    ``timeout_s`` seconds."""
    end = time.monotonic() + timeout_s
    last = ""
    while True:
        dead = group.first_dead()
        if dead is not None:
            raise RuntimeError(f"process {dead.name} exited during start-up:\n{dead.log_tail()}")
        waiting = ", ".join(c.name for c in checks if not c.satisfied())
        if not waiting:
            return
        if waiting != last:
            last = waiting
            say(f"waiting for: {last}")
        if time.monotonic() > end:
            raise RuntimeError(f"graph did not connect within {timeout_s} s: {last}")
        time.sleep(poll_s)
