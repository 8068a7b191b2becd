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

While the graph runs the supervisor watches every process (:class:`~v2vlc_core.graph.processes.Watch`):
an exit is reported at once (a progress line with the process, its exit code and when); a CAV node
or a link is started again (at most ``processes.RESTARTS`` times, after a short back-off) and a
line says when its vehicle's features are fused again; the ego node, the recorder or a replay that
fails ends the run at once (the replay would otherwise wait for every frame's output). The summary
JSON lists every exit (``process_exits``, ``ended_by``). Exit status: 0 all frames out and no
process exited; 1 an error (start-up, a frame missing); :data:`EXIT_PROCESS` a process of the graph
exited during the run (results are still written); 130 interrupted.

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
from .params import CavParams, LinkParams, ReplayParams
from .plan import GraphPlan, Hosts, PlanError, make_plan
from .processes import Exit, Proc, ProcessGroup, Watch, wait_ready
from .results import ResultsTail, progress_line, summarise_run, summary_lines, write_summary

#: Zenoh declarations propagate after the peers connect: the pause before the replay starts.
DECLARE_S = 0.3
#: After the replay exits: how long past the ego's give-up the last frames may still come.
TAIL_S = 5.0
#: The exit status of a run in which a process of the graph exited.
EXIT_PROCESS = 3


class GraphExit(RuntimeError):
    """A process the run cannot go on without exited (the ego node, the recorder, a failed replay)."""


def restartable(proc: Proc) -> bool:
    """CAV nodes and links are started again when they exit; the ego, recorder and replay not."""
    return isinstance(proc.spec.params, (CavParams, LinkParams))


def expected_exit(proc: Proc) -> bool:
    """A replay that played its frames exits 0: the normal end, not a fault."""
    return isinstance(proc.spec.params, ReplayParams) and proc.p.returncode == 0


def open_bag(sc: dict, out: Path):
    """The run's scene bag, described (``scenes.bag.open_scene_bag``: metadata and counts; the
    frames are streamed where needed, so memory does not grow with the bag); a ``scene`` folder is
    first converted to ``<out>/scene.mcap`` (and ``sc["bag"]`` names it from then on)."""
    from ..scenes.bag import open_scene_bag, scene_to_bag

    if sc.get("scene"):
        bag = out / "scene.mcap"
        scene_to_bag(sc["scene"], bag, ego_id=sc.get("ego"))
        sc["bag"] = str(bag)
    return open_scene_bag(sc["bag"])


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
        self.watch = Watch(self.group, restartable, expected_exit)
        self.checks = {}   # process name -> its ReadyCheck (the restarted ones are checked again)
        self.cfg = None    # the checkpoint's config (prepare)

    def say(self, text: str) -> None:
        """A progress line (unless the run is quiet)."""
        if self.progress:
            print(f"[v2vlc up] {text}", flush=True)

    def prepare(self) -> GraphPlan:
        """Read the bag and plan the run. Raises PlanError when the scenario does not fit it. The
        checkpoint's config is read now (torch's import takes ~1 s), so that the results of a run
        that ends early are written at once."""
        from ..checkpoint import read_checkpoint

        self.bag = open_bag(self.sc, self.out)
        self.plan = make_plan(self.sc, [str(c) for c in self.bag.cav_ids], str(self.bag.ego_id),
                              len(self.bag.timestamps))
        for log in self.plan.hop_logs().values():   # appended by the nodes: not an earlier run's marks
            log.unlink(missing_ok=True)
        self._feature_reader_memory()
        self.cfg = read_checkpoint(self.sc["checkpoint"])["config_obj"]
        return self.plan

    def _feature_reader_memory(self) -> None:
        """With the shipped Fast DDS profile: this run's copy, whose readers of the CAVs' feature
        topics free each sample once taken (``rosenv.run_fastdds_profile``), for every process.
        A profile of the user's own is left as it is."""
        from .. import rosenv
        from ..topics import FEATURE, vehicle_topic

        env = self.group.env
        shipped = rosenv.fastdds_profile(rosenv.find_layout())
        current = env.get("FASTRTPS_DEFAULT_PROFILES_FILE")
        if shipped is None or (current and Path(current).resolve() != shipped.resolve()):
            return
        topics = [vehicle_topic(c, FEATURE) for c in self.plan.cavs]
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(rosenv.run_fastdds_profile(shipped, topics,
                                                                                self.out / "fastdds_profiles.xml"))
        env["RMW_FASTRTPS_USE_QOS_FROM_XML"] = "1"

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

    def _vehicles_of(self, ex: Exit) -> set[str]:
        """The CAVs whose features stop with process ``ex``: its vehicle, all CAVs for the ego's link."""
        proc = next(p for p in self.group.procs if p.name == ex.process)
        v = str(proc.spec.params.vehicle_id)
        return set(self.plan.cavs) if v == self.plan.ego else {v}

    def _backs(self) -> None:
        """Mark (and say) each restarted process whose ready check holds again, in a file its new
        process wrote."""
        for ex in self.watch.exits:
            check = self.checks.get(ex.process)
            if ex.restarted_ns is None or ex.ready_ns is not None or check is None:
                continue
            try:
                fresh = check.path.stat().st_mtime_ns > ex.restarted_ns
            except OSError:
                continue
            if fresh and check.satisfied():
                ex.ready_ns = time.time_ns()
                ex.ready_after_s = round((ex.ready_ns - ex.restarted_ns) / 1e9, 3)
                self.say(f"{ex.process} is back (ready) {ex.ready_after_s:.1f} s after its restart")

    def _rejoins(self, new: list[dict], first: int) -> None:
        """Mark each restarted process whose vehicles are all fused again in a frame published
        after its restart (and say so): ``rejoined_after_s`` from its being ready again (from the
        restart while that was not seen). ``new`` are the records from frame ``first`` (1-based) on."""
        for ex in self.watch.exits:
            if ex.restarted_ns is None or ex.rejoined_after_s is not None:
                continue
            want = self._vehicles_of(ex)
            for i, r in enumerate(new, first):
                if r["t_pub_ns"] > ex.restarted_ns and want <= {str(c) for c in r["fused_ids"]}:
                    since = ex.ready_ns or ex.restarted_ns
                    ex.rejoined_after_s = round(max(0, r["t_pub_ns"] - since) / 1e9, 3)
                    ex.rejoined_after_restart_s = round(max(0, r["t_pub_ns"] - ex.restarted_ns) / 1e9, 3)
                    ex.rejoin_frame = i
                    self.say(f"{ex.process} rejoined: {sorted(want)} fused again in frame {i}, "
                             f"{ex.rejoined_after_s:.2f} s after it was {'ready' if ex.ready_ns else 'restarted'}"
                             f" ({ex.rejoined_after_restart_s:.2f} s after its restart"
                             f"{', by its warm spare' if ex.from_spare else ''})")
                    break

    def _watch(self, shown: int) -> None:
        """Report new exits, start due restarts; raise GraphExit when the run cannot go on."""
        for ex in self.watch.poll(shown):
            self.say(ex.line())
            if ex.action == "end_run":
                raise GraphExit(ex.line())

    def _follow(self, rep: Proc, tail: ResultsTail) -> None:
        """Until every frame is out (progress line per frame), the time limit passes, or the
        replay has exited and the ego's give-up for the last frames has passed; every process
        watched meanwhile."""
        plan, give_up = self.plan, float(self.sc["give_up_s"])
        shown = 0
        end = time.monotonic() + plan.run_limit_s()
        while time.monotonic() < end:
            self._backs()   # before _rejoins: a rejoin is timed from the restarted node being back
            new = tail.read_new()
            if new:
                self._rejoins(new, shown + 1)
                shown += len(new)
                self.say(progress_line(new[-1], shown, plan.n_frames))
            self._watch(shown)
            if shown >= plan.n_frames:
                break
            if not rep.running():
                end = min(end, time.monotonic() + give_up + TAIL_S)
            time.sleep(0.05)

    def _run_graph(self, t0: float, tail: ResultsTail) -> float:
        """Start, wait for, and play the graph; returns the seconds from ready to the last frame."""
        plan = self.plan
        for spec in plan.nodes():
            self.group.start(spec)
            if self.sc.get("spares") and isinstance(spec.params, CavParams):
                self.group.start_spare(spec)   # warm, waiting: takes the CAV node's place if it dies
        self.checks = {c.name: c for c in plan.ready_checks()}
        wait_ready(self.group, plan.ready_checks(), float(self.sc.get("startup_timeout_s", 90.0)), self.say)
        t_ready = time.monotonic()
        self.watch.t0 = t_ready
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
        except V2VLCError as exc:   # a bag that cannot be read: one line
            print(f"v2vlc up: error: {exc}", file=sys.stderr)
            return 1
        self.say(plan.describe())
        tail = ResultsTail(plan.results, keep=False)   # records are read again for the summary
        rc, t_run = 0, 0.0
        try:
            if self.sc.get("netns"):
                self.make_hosts()
            t_run = self._run_graph(t0, tail)
        except KeyboardInterrupt:
            self.say("interrupted: shutting down")
            rc = 130
        except GraphExit as exc:
            print(f"v2vlc up: error: {exc}", file=sys.stderr)
            rc = EXIT_PROCESS
        except (RuntimeError, SystemExit, V2VLCError) as exc:
            print(f"v2vlc up: error: {exc}", file=sys.stderr)
            rc = 1
        finally:
            t_stop = time.monotonic()
            codes = self.group.stop_all()
            self.say(f"stopped in {time.monotonic() - t_stop:.1f} s: {codes}")
            if self.medium is not None:
                self.medium.down()
                self.say("network namespaces removed")
        if rc in (0, 130, EXIT_PROCESS):
            results = ResultsTail(self.plan.results).read()
            summary = summarise_run(self.sc, self.plan, self.bag, results, codes, t_run, self.watch.exits,
                                    cfg=self.cfg)
            write_summary(summary, self.sc["json"])
            for line in summary_lines(summary, self.sc["json"]):
                self.say(line)
            if rc == 0 and self.watch.exits:
                print(f"v2vlc up: error: {len(self.watch.exits)} process exit(s) during the run: "
                      f"{[e.process for e in self.watch.exits]} (see process_exits in {self.sc['json']})",
                      file=sys.stderr)
                rc = EXIT_PROCESS
            elif rc == 0 and summary["frames_out"] < self.plan.n_frames:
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
