"""Scenario supervisor behind `v2vlc up`: every node its own process, one ROS domain per vehicle.

The run, with its collaborators: the bag (a scene folder is converted first) gives the
:class:`~v2vlc_core.graph.plan.GraphPlan` (vehicles, domains, Zenoh port, typed node parameters);
a :class:`~v2vlc_core.graph.processes.ProcessGroup` starts links, nodes and recorder together and
waits until every link has its Zenoh peer(s) and every node reports ``ready`` (all its inputs have
publishers); then bag_replay starts (its own barrier checks the subscribers in each domain; with
rate 0 it paces on the ego's last output of each frame). The ego's results are followed with
:class:`~v2vlc_core.graph.results.ResultsTail` until every frame is out. At the end (or on Ctrl-C /
SIGTERM) the group is stopped (SIGINT, SIGTERM, SIGKILL), and :mod:`v2vlc_core.graph.results`
writes per-frame detections in the ``eval.evaluate.frames_to_json`` format plus timings, and AP
when ground truth is available.

This module imports no ROS package: the nodes it starts need the ROS environment, which they
inherit. Run through ``v2vlc up`` (which validates the scenario file), or directly:
``python -m v2vlc_core.graph.supervisor --resolved <scenario.resolved.json>`` under
``v2vlc_core.rosenv``.

With ``netns: true`` (``v2vlc up --netns``) the vehicles are hosts: a
:class:`~v2vlc_core.radio.medium.RadioMedium` gives each its own network namespace before any
process starts (the kernel applies the radio's rate and datagram loss,
``radio.medium.split_channel``), every process of a vehicle runs in it, and it is removed after
the processes are stopped, on every way out.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from ..errors import V2VLCError
from .plan import GraphPlan, Hosts, PlanError, make_plan
from .processes import Proc, ProcessGroup, wait_ready
from .results import ResultsTail, progress_line, summarise_run, summary_lines, write_summary

#: Zenoh declarations propagate after the peers connect: the pause before the replay starts.
DECLARE_S = 0.3
#: After the replay exits: how long past the ego's give-up the last frames may still come.
TAIL_S = 5.0


def open_bag(sc: dict, out: Path):
    """The run's scene bag, read; a ``scene`` folder is first converted to ``<out>/scene.mcap``
    (and ``sc["bag"]`` names it from then on)."""
    from ..scenes.bag import read_scene_bag, scene_to_bag

    if sc.get("scene"):
        bag = out / "scene.mcap"
        scene_to_bag(sc["scene"], bag, ego_id=sc.get("ego"))
        sc["bag"] = str(bag)
    return read_scene_bag(sc["bag"])


class Supervisor:
    """One scenario run (see the module docstring): plan, process group, results."""

    def __init__(self, sc: dict):
        self.sc = sc
        self.out = Path(sc["out_dir"])
        self.group = ProcessGroup(self.out / "logs", self.out / "pids.json")
        self.progress = bool(sc.get("progress", True))
        self.plan: GraphPlan | None = None
        self.bag = None
        self.medium = None   # the radio.medium.RadioMedium of a run with vehicles as hosts

    def say(self, text: str) -> None:
        """A progress line (unless the run is quiet)."""
        if self.progress:
            print(f"[v2vlc up] {text}", flush=True)

    def prepare(self) -> GraphPlan:
        """Read the bag and plan the run. Raises PlanError when the scenario does not fit it."""
        self.bag = open_bag(self.sc, self.out)
        self.plan = make_plan(self.sc, [str(c) for c in self.bag.cav_ids], str(self.bag.ego_id),
                              len(self.bag.timestamps))
        return self.plan

    def make_hosts(self) -> None:
        """Vehicles as hosts: the namespaces, and the plan's processes put on them."""
        from ..radio.medium import RadioMedium, remove_stale, split_channel

        gone = remove_stale()
        if gone:
            self.say(f"removed {len(gone)} namespace(s) of runs that were killed: {gone}")
        radio, _ = split_channel(self.sc["channel"])
        self.medium = RadioMedium(self.plan.vehicles, radio).up()
        self.plan = replace(self.plan, hosts=Hosts.of(self.medium))
        self.say(f"vehicles as hosts: {dict(self.plan.hosts.address)}, radio {radio}")

    def _follow(self, rep: Proc, tail: ResultsTail) -> None:
        """Until every frame is out (progress line per frame), the time limit passes, or the
        replay has exited and the ego's give-up for the last frames has passed."""
        plan, give_up = self.plan, float(self.sc["give_up_s"])
        shown = 0
        end = time.monotonic() + plan.run_limit_s()
        while time.monotonic() < end:
            done = tail.read()
            if len(done) != shown:
                shown = len(done)
                self.say(progress_line(done[-1], shown, plan.n_frames))
            if shown >= plan.n_frames:
                break
            if not rep.running():
                end = min(end, time.monotonic() + give_up + TAIL_S)
                if rep.p.returncode != 0:
                    raise RuntimeError(f"bag_replay failed (exit {rep.p.returncode}); see {rep.log}")
            time.sleep(0.05)

    def _run_graph(self, t0: float, tail: ResultsTail) -> float:
        """Start, wait for, and play the graph; returns the seconds from ready to the last frame."""
        plan = self.plan
        for spec in plan.nodes():
            self.group.start(spec)
        wait_ready(self.group, plan.ready_checks(), float(self.sc.get("startup_timeout_s", 90.0)), self.say)
        t_ready = time.monotonic()
        self.say(f"graph connected in {t_ready - t0:.1f} s; replay starts")
        time.sleep(DECLARE_S)
        rep, *_ = [self.group.start(spec) for spec in plan.replays()]
        self._follow(rep, tail)
        t_run = time.monotonic() - t_ready
        try:
            rep.p.wait(timeout=3.0)   # let the replay finish its linger and print its summary
        except subprocess.TimeoutExpired:
            pass
        return t_run

    def run(self) -> int:
        """The whole run; returns the exit code (0, 1 on an error or missing frames, 130 when
        interrupted). Every process is stopped on every way out; what was produced is written
        after a normal end and after an interrupt."""
        t0 = time.monotonic()
        try:
            plan = self.prepare()
        except PlanError as exc:
            print(exc, file=sys.stderr)
            return 1
        self.say(plan.describe())
        tail = ResultsTail(plan.results)
        rc, t_run = 0, 0.0
        try:
            if self.sc.get("netns"):
                self.make_hosts()
            t_run = self._run_graph(t0, tail)
        except KeyboardInterrupt:
            self.say("interrupted: shutting down")
            rc = 130
        except (RuntimeError, SystemExit, V2VLCError) as exc:
            print(f"v2vlc up: error: {exc}", file=sys.stderr)
            rc = 1
        finally:
            codes = self.group.stop_all()
            self.say(f"stopped: {codes}")
            if self.medium is not None:
                self.medium.down()
                self.say("network namespaces removed")
        if rc in (0, 130):
            summary = summarise_run(self.sc, self.plan, self.bag, tail.read(), codes, t_run)
            write_summary(summary, self.sc["json"])
            for line in summary_lines(summary, self.sc["json"]):
                self.say(line)
            if rc == 0 and summary["frames_out"] < self.plan.n_frames:
                print(f"v2vlc up: error: {summary['frames_out']} of {self.plan.n_frames} frames produced",
                      file=sys.stderr)
                rc = 1
        return rc


def stop_with_parent() -> None:
    """Linux: have the kernel send this process SIGTERM when its parent dies, so a front end
    killed with SIGKILL still gets its graph stopped (and the namespaces removed). Elsewhere a
    no-op."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return


def main(argv=None) -> int:
    """``python -m v2vlc_core.graph.supervisor --resolved <scenario.resolved.json>``."""
    ap = argparse.ArgumentParser(prog="python -m v2vlc_core.graph.supervisor",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--resolved", required=True, help="scenario JSON written by `v2vlc up`")
    args = ap.parse_args(argv)
    sup = Supervisor(json.loads(Path(args.resolved).read_text()))

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    # explicitly: a process started in the background by a non-interactive shell (`v2vlc up ... &`
    # in a script, CI) inherits SIGINT as ignored, and Ctrl-C / kill -INT would not stop the graph
    signal.signal(signal.SIGINT, signal.default_int_handler)
    parent = os.getppid()
    stop_with_parent()
    if os.getppid() != parent:   # the parent died before the kernel was told
        return 130
    return sup.run()


if __name__ == "__main__":
    sys.exit(main())
