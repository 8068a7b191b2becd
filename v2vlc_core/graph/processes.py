"""A group of node processes: started with their logs, watched until ready and while they run,
restarted when allowed, stopped for sure.

Every process gets its own session (= its own process group), so a terminal's Ctrl-C reaches the
supervisor only, which then stops every group in order: SIGINT, then SIGTERM, then SIGKILL
(:data:`STOP_STEPS`), then a last SIGKILL to each group for grandchildren. So nothing outlives the
supervisor and every Zenoh session is closed by its own process.

:class:`Watch` follows the group during a run: every process that exits is reported once (an
:class:`Exit`), and one its policy allows is started again after a short back-off, at most
:data:`RESTARTS` times (a process that keeps dying is given up, not restarted for ever).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .plan import ProcessSpec, ReadyCheck

#: (signal, seconds to wait for every process to exit) in order.
STOP_STEPS = ((signal.SIGINT, 8.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0))
#: restarts of one process at most, and the back-off before each (seconds, the last one repeats)
RESTARTS = 3
BACKOFF_S = (0.5, 1.0, 2.0)
#: after a warm spare took over: how long before the next spare of that process starts (its
#: start-up - Python, torch, the model - would compete for the cores of the one that just joined)
SPARE_DELAY_S = 3.0


@dataclass
class Proc:
    """A started process: its name, Popen and log file."""

    name: str
    p: subprocess.Popen
    log: Path
    spec: ProcessSpec | None = None
    starts: int = 1   # 1 + the restarts so far
    reported: bool = False   # its exit was reported by a Watch
    from_spare: bool = False   # this start was a warm spare taking over

    def running(self) -> bool:
        return self.p.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of its log."""
        try:
            return "".join(self.log.read_text().splitlines(True)[-lines:])
        except OSError:
            return ""


@dataclass
class Spare:
    """A warm spare of a process: started with ``standby_trigger`` set, it has done its slow
    start-up and joins the graph once ``trigger`` exists."""

    proc: Proc
    trigger: Path


class ProcessGroup:
    """The processes of one run; ``pids.json`` (name -> pid, spares as ``<name>~spare``) is
    rewritten at every start. ``spares``: name -> the :class:`Spare` that :meth:`restart` hands
    the process's place to."""

    def __init__(self, logs: Path, pids_file: Path, env: Mapping[str, str] | None = None):
        self.logs = Path(logs)
        self.logs.mkdir(parents=True, exist_ok=True)
        self.pids_file = Path(pids_file)
        self.env = dict(os.environ if env is None else env)
        self.procs: list[Proc] = []
        self.spares: dict[str, Spare] = {}
        self._spare_count = 0

    def _popen(self, spec: ProcessSpec, log: Path, mode: str) -> subprocess.Popen:
        env = dict(self.env)
        env["ROS_DOMAIN_ID"] = str(spec.domain)
        env["PYTHONUNBUFFERED"] = "1"
        with open(log, mode) as fh:
            if mode == "a":
                fh.write("\n--- v2vlc up: restarted ---\n")
                fh.flush()
            return subprocess.Popen(spec.command(), env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)

    def _write_pids(self) -> None:
        pids = {pr.name: pr.p.pid for pr in self.procs}
        pids.update({f"{name}~spare": sp.proc.p.pid for name, sp in self.spares.items()})
        self.pids_file.write_text(json.dumps(pids))

    def start_spare(self, spec: ProcessSpec) -> Spare:
        """Start a warm spare of ``spec`` (its params must take ``standby_trigger``): the same
        process, waiting before it joins; its log is ``<logs>/<name>.spare<k>.log``."""
        from dataclasses import replace

        self._spare_count += 1
        trigger = self.logs / f"{spec.name}.spare{self._spare_count}.go"
        trigger.unlink(missing_ok=True)
        spare_spec = replace(spec, params=replace(spec.params, standby_trigger=str(trigger)))
        log = self.logs / f"{spec.name}.spare{self._spare_count}.log"
        sp = Spare(Proc(spec.name, self._popen(spare_spec, log, "w"), log, spare_spec), trigger)
        self.spares[spec.name] = sp
        self._write_pids()
        return sp

    def start(self, spec: ProcessSpec) -> Proc:
        """Start ``spec`` in its ROS domain, stdout and stderr to ``<logs>/<name>.log``."""
        log = self.logs / f"{spec.name}.log"
        proc = Proc(spec.name, self._popen(spec, log, "w"), log, spec)
        self.procs.append(proc)
        self._write_pids()
        return proc

    def has_spare(self, name: str) -> bool:
        """Whether process ``name`` has a live warm spare."""
        sp = self.spares.get(name)
        return sp is not None and sp.proc.running()

    def restart(self, proc: Proc) -> Proc:
        """Start ``proc``'s spec again in its place (the log goes on, pids.json has the new pid);
        when it has a live warm spare, the spare is told to join instead (its own log). Returns
        the process now in its place (``from_spare`` tells which way)."""
        if proc.running():
            raise RuntimeError(f"{proc.name} is still running")
        try:   # what its process group left behind (children of a killed node)
            os.killpg(proc.p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        sp = self.spares.pop(proc.name, None)
        if sp is not None and sp.proc.running():
            sp.trigger.touch()
            new = Proc(proc.name, sp.proc.p, sp.proc.log, proc.spec, proc.starts + 1, from_spare=True)
        else:
            new = Proc(proc.name, self._popen(proc.spec, proc.log, "a"), proc.log, proc.spec, proc.starts + 1)
        self.procs[self.procs.index(proc)] = new
        self._write_pids()
        return new

    def first_dead(self) -> Proc | None:
        """The first process that has exited, if any."""
        return next((pr for pr in self.procs if not pr.running()), None)

    def _all(self) -> list[Proc]:
        return [*self.procs, *(sp.proc for sp in self.spares.values())]

    def _signal_all(self, sig) -> None:
        for pr in self._all():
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
            while time.monotonic() < end and any(pr.running() for pr in self._all()):
                time.sleep(poll_s)
        # also reap anything left in the groups (children of children)
        for pr in self._all():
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


@dataclass
class Exit:
    """One process that exited while the graph ran: ``t_s`` seconds into the run, with
    ``frames_out`` frames out of the ego by then; ``action`` is what the supervisor did:
    ``restart`` (``restarts`` so far, the last one ``restarted_s`` into the run; set by the
    supervisor: ready again ``ready_after_s`` after that restart, and ``rejoined_after_s`` after
    that - ``rejoined_after_restart_s`` after the restart - its vehicle's features were fused
    again, in frame ``rejoin_frame``; ``from_spare``: a warm spare took over), ``gave_up`` (no
    restart left) or ``end_run`` (a process the run cannot go on without)."""

    process: str
    code: int | None
    t_s: float
    frames_out: int
    action: str
    restarts: int = 0
    restarted_s: float | None = None
    ready_after_s: float | None = None
    rejoined_after_s: float | None = None
    rejoined_after_restart_s: float | None = None   # the same from the restart itself
    rejoin_frame: int | None = None
    from_spare: bool = False   # the restart was a warm spare taking over (ProcessGroup.start_spare)
    log: str = ""
    restarted_ns: int | None = field(default=None, repr=False)   # wall clock of the last restart
    ready_ns: int | None = field(default=None, repr=False)       # wall clock when it was ready again

    def line(self) -> str:
        """The progress line that reports the exit."""
        spare = ", its warm spare takes over" if self.from_spare else ""
        what = {"restart": f"restarting it ({self.restarts + 1}/{RESTARTS}{spare})",
                "gave_up": f"not restarted again ({RESTARTS} restarts used)",
                "end_run": "ending the run"}[self.action]
        return (f"process {self.process} exited (exit code {self.code}) {self.t_s:.1f} s into the run, "
                f"after {self.frames_out} frame(s): {what}; log {self.log}")

    def as_dict(self) -> dict:
        """The summary JSON's record of the exit."""
        d = asdict(self)
        del d["restarted_ns"], d["ready_ns"]
        return d


@dataclass
class Watch:
    """The group during a run: :meth:`poll` reports each exited process once and restarts those
    ``restartable(proc)`` allows (after :data:`BACKOFF_S`, at most :data:`RESTARTS` times);
    ``expected(proc)`` says an exit is the normal end (the replay's exit 0)."""

    group: ProcessGroup
    restartable: Callable[[Proc], bool]
    expected: Callable[[Proc], bool]
    t0: float = field(default_factory=time.monotonic)
    retries: int = RESTARTS
    exits: list[Exit] = field(default_factory=list)
    _due: dict = field(default_factory=dict)     # name -> (monotonic time of its restart, Exit)
    _spare_due: dict = field(default_factory=dict)   # name -> monotonic time to start its next spare

    def poll(self, frames_out: int, now: float | None = None) -> list[Exit]:
        """The exits new since the last call; due restarts are started."""
        now = time.monotonic() if now is None else now
        new = []
        for proc in list(self.group.procs):
            if proc.running() or proc.reported:
                continue
            proc.reported = True
            if self.expected(proc):
                continue
            used = proc.starts - 1
            action = ("restart" if used < self.retries else "gave_up") if self.restartable(proc) else "end_run"
            ex = Exit(proc.name, proc.p.returncode, round(now - self.t0, 3), frames_out, action, restarts=used,
                      log=str(proc.log))
            if action == "restart":
                ex.from_spare = self.group.has_spare(proc.name)
                self._due[proc.name] = (now + BACKOFF_S[min(used, len(BACKOFF_S) - 1)], ex)
            self.exits.append(ex)
            new.append(ex)
        for name, (due, ex) in list(self._due.items()):
            if now >= due:
                del self._due[name]
                proc = next(p for p in self.group.procs if p.name == name)
                now_proc = self.group.restart(proc)
                ex.restarts += 1
                ex.restarted_s = round(time.monotonic() - self.t0, 3)
                ex.restarted_ns = time.time_ns()
                ex.from_spare = now_proc.from_spare
                if now_proc.from_spare and ex.restarts < self.retries:
                    # the next spare, once the one that took over had its cores for a while
                    self._spare_due[name] = now + SPARE_DELAY_S
        for name, due in list(self._spare_due.items()):
            if now >= due:
                del self._spare_due[name]
                proc = next(p for p in self.group.procs if p.name == name)
                self.group.start_spare(proc.spec)
        return new

    def fatal(self) -> Exit | None:
        """The first exit the run cannot go on without, if any."""
        return next((e for e in self.exits if e.action == "end_run"), None)
