"""`cityar launch`: start a node graph, each node its own process, from one YAML file.

The launcher prefixes every log line with its node's name, restarts a node that dies (with
exponential backoff, up to the node's ``max_restarts``), stops everything on Ctrl-C / SIGTERM
within 5 s, and exits non-zero when a node failed for good. A node that exits with
``ros_env.EXIT_PERMANENT`` (78: bad parameters, a missing or damaged database) failed on
something a restart cannot change: it is not restarted, the graph is stopped, and the
launcher's last line names the node with its last log line (the reason). Children get the project's FastDDS
profile (16 MB shared-memory segment) through ``ros_env.node_env``; a child that dies without
closing them (SIGKILL, a crash) leaves its segments in /dev/shm, and the launcher removes those of
its own children (``cityar_ros.shm_segments``). Config format:
``cityar_tracker.graph.launch_config``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from importlib.resources import files
from pathlib import Path

import yaml

from cityar_ros.ros_env import EXIT_PERMANENT, node_env
from cityar_ros.shm_segments import remove_dead_segments, segments_of
from cityar_store.lod_choice import add_lod_argument
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.launch_config import (
    NodeSpec,
    load_config,
    with_sim_time,
    with_store_lod,
)

DEFAULT_CONFIG = Path(str(files("cityar_tracker.graph") / "graph.yaml"))
BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 10.0
# A node that ran this long before dying starts its restart count afresh.
STABLE_AFTER_S = 30.0
STOP_SIGINT_WAIT_S = 3.0
STOP_SIGTERM_WAIT_S = 1.5
# How often the running children's FastDDS segments are looked up (to remove them once dead).
SEGMENT_SCAN_S = 0.5
# A child's last log lines kept to say why it failed.
LAST_LINES = 5


@dataclass
class _Child:
    spec: NodeSpec
    popen: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    restart_at: float | None = None
    state: str = "starting"  # running | waiting | done | failed
    segments: set[Path] = field(default_factory=set)  # its FastDDS shared-memory segments
    last_lines: deque[str] = field(default_factory=lambda: deque(maxlen=LAST_LINES))
    pump: threading.Thread | None = None  # forwards its output to the log


class Launcher:
    """Runs and supervises the processes of one launch config."""

    def __init__(
        self,
        specs: list[NodeSpec],
        env: dict[str, str],
        log=sys.stdout,
        workdir: Path | None = None,
    ) -> None:
        self._children = [_Child(s) for s in specs]
        self._env = env
        self._log = log
        self._log_lock = threading.Lock()
        self._stop = threading.Event()
        self._tmp = tempfile.TemporaryDirectory(prefix="cityar-launch-")
        self._workdir = workdir
        self.failed: list[str] = []
        # The nodes that exited with EXIT_PERMANENT, with their last log line (the reason).
        self.permanent: dict[str, str] = {}
        self.interrupted_by: str | None = None

    def log(self, source: str, line: str) -> None:
        with self._log_lock:
            self._log.write(f"[{source}] {line.rstrip()}\n")
            self._log.flush()

    def request_stop(self, signum: int | None = None, _frame: object = None) -> None:
        """Stop the graph; ``signum``: the signal that asked (kept in ``interrupted_by``)."""
        if signum is not None:
            self.interrupted_by = signal.Signals(signum).name
        self._stop.set()

    def command(self, spec: NodeSpec) -> list[str]:
        params_file = Path(self._tmp.name) / f"{spec.name}.yaml"
        params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
        cmd = [
            sys.executable,
            "-m",
            spec.module,
            *spec.args,
            "--ros-args",
            "-r",
            f"__node:={spec.name}",
        ]
        cmd += ["--params-file", str(params_file)]
        for src, dst in spec.remap.items():
            cmd += ["-r", f"{src}:={dst}"]
        return cmd

    def _start(self, child: _Child) -> None:
        child.popen = subprocess.Popen(
            self.command(child.spec),
            env=self._env,
            cwd=self._workdir,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C reaches the launcher only; it stops the children
            text=True,
            errors="replace",
        )
        child.started_at = time.monotonic()
        child.restart_at = None
        child.state = "running"
        self.log(
            "launch", f"started {child.spec.name} (pid {child.popen.pid}): {child.spec.module}"
        )
        child.last_lines.clear()
        child.pump = threading.Thread(target=self._pump, args=(child, child.popen), daemon=True)
        child.pump.start()

    def _pump(self, child: _Child, popen: subprocess.Popen) -> None:
        assert popen.stdout is not None
        for line in popen.stdout:
            if line.strip():
                child.last_lines.append(line.rstrip())
            self.log(child.spec.name, line)

    def pid(self, name: str) -> int | None:
        """The pid of a running node (tests use it to kill one)."""
        for c in self._children:
            if c.spec.name == name and c.popen is not None and c.popen.poll() is None:
                return c.popen.pid
        return None

    def run(self) -> int:
        """Start the nodes, supervise them until the required ones end or a stop is requested,
        stop them all (also when interrupted) and return the launch's exit code. In the main
        thread SIGINT and SIGTERM request the stop: the children run in their own sessions, so
        neither reaches them, and a killed launcher must not leave its graph running."""
        handled = (signal.SIGINT, signal.SIGTERM)
        in_main = threading.current_thread() is threading.main_thread()
        previous = (
            {sig: signal.signal(sig, self.request_stop) for sig in handled} if in_main else {}
        )
        try:
            return self._supervise()
        finally:
            self._stop_all()
            for child in self._children:
                self._remove_segments(child)
            self._tmp.cleanup()
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _supervise(self) -> int:
        for child in self._children:
            self._start(child)
        exit_code = 0
        last_segment_scan = 0.0
        while not self._stop.wait(0.05):
            now = time.monotonic()
            if now - last_segment_scan >= SEGMENT_SCAN_S:
                last_segment_scan = now
                for child in self._children:
                    if child.state == "running" and child.popen is not None:
                        child.segments |= segments_of(child.popen.pid)
            for child in self._children:
                if (
                    child.state == "waiting"
                    and child.restart_at is not None
                    and now >= child.restart_at
                ):
                    self._start(child)
                if child.state != "running" or child.popen is None:
                    continue
                rc = child.popen.poll()
                if rc is None:
                    continue
                code = self._on_exit(child, rc, now)
                exit_code = exit_code or code
            if all(c.state in ("done", "failed") for c in self._children):
                break
        if self.failed:
            self.log("launch", f"failed for good: {', '.join(self.failed)}")
            for name, reason in self.permanent.items():
                self.log("launch", f"{name} cannot run (exit {EXIT_PERMANENT}): {reason}")
            return 1
        return exit_code

    def _on_exit(self, child: _Child, rc: int, now: float) -> int:
        """Decide what a node's exit means; returns a non-zero launch exit code to remember."""
        self._remove_segments(child)
        spec = child.spec
        if rc == EXIT_PERMANENT and not spec.required:
            if child.pump is not None:
                child.pump.join(timeout=1.0)  # its last line is the reason
            reason = child.last_lines[-1] if child.last_lines else "no reason logged"
            child.state = "failed"
            self.failed.append(spec.name)
            self.permanent[spec.name] = reason
            self.log(
                "launch",
                f"{spec.name} exited with code {rc} (permanent: restarting cannot help): "
                "not restarted; stopping all",
            )
            self._stop.set()
            return 0
        if spec.required:
            self.log("launch", f"{spec.name} (required) exited with code {rc}; stopping all")
            child.state = "done" if rc == 0 else "failed"
            if rc != 0:
                self.failed.append(spec.name)
            self._stop.set()
            return 0
        if not spec.respawn:
            child.state = "done" if rc == 0 else "failed"
            self.log("launch", f"{spec.name} exited with code {rc}")
            if rc != 0:
                self.failed.append(spec.name)
            return 0
        if now - child.started_at > STABLE_AFTER_S:
            child.restarts = 0
        if child.restarts >= spec.max_restarts:
            child.state = "failed"
            self.failed.append(spec.name)
            self.log(
                "launch",
                f"{spec.name} exited with code {rc} after {child.restarts} restarts: giving up",
            )
            return 0
        delay = min(BACKOFF_FIRST_S * 2**child.restarts, BACKOFF_MAX_S)
        child.restarts += 1
        child.state = "waiting"
        child.restart_at = now + delay
        self.log(
            "launch",
            f"{spec.name} exited with code {rc}; restarting in {delay:.1f} s "
            f"(restart {child.restarts}/{spec.max_restarts})",
        )
        return 0

    def _remove_segments(self, child: _Child) -> None:
        """Remove the shared-memory segments a dead child left (none after a clean exit); only
        those whose lock no process holds (``shm_segments``), so a live one is never touched."""
        if not child.segments:
            return
        removed = remove_dead_segments(min_age_s=0.0, only=child.segments)
        child.segments -= set(removed)
        if removed:
            self.log(
                "launch",
                f"removed {len(removed)} shared-memory segment(s) {child.spec.name} left in "
                f"{removed[0].parent}",
            )

    def _stop_all(self) -> None:
        running = [
            c.popen for c in self._children if c.popen is not None and c.popen.poll() is None
        ]
        for sig, wait_s in (
            (signal.SIGINT, STOP_SIGINT_WAIT_S),
            (signal.SIGTERM, STOP_SIGTERM_WAIT_S),
        ):
            for p in running:
                _signal_group(p, sig)
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline and any(p.poll() is None for p in running):
                time.sleep(0.02)
            running = [p for p in running if p.poll() is None]
            if not running:
                return
        for p in running:
            _signal_group(p, signal.SIGKILL)
            self.log("launch", f"killed pid {p.pid} (did not stop in time)")
        for p in running:
            p.wait()


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, sig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "config",
        nargs="?",
        type=Path,
        default=DEFAULT_CONFIG,
        help="launch YAML, ROS 2 parameter-file format (default: the full graph)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NODE.PARAM=VALUE",
        help="override a node parameter (VALUE parsed as YAML); repeatable",
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for every node")
    parser.add_argument(
        "--localhost",
        action="store_true",
        help="discovery on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE)",
    )
    parser.add_argument(
        "--use-sim-time",
        action="store_true",
        help="every node on /clock's time (use_sim_time), for a bag played with cityar play --clock",
    )
    add_lod_argument(parser, "the store node draws each object")
    parser.add_argument("--dry-run", action="store_true", help="print the node commands and exit")


def apply_overrides(specs: list[NodeSpec], overrides: list[str]) -> list[NodeSpec]:
    """Apply ``NODE.PARAM=VALUE`` overrides; raises TrackerError on an unknown node."""
    by_name = {s.name: s for s in specs}
    for item in overrides:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not param:
            raise TrackerError(f"--set {item!r}: expected NODE.PARAM=VALUE")
        if node not in by_name:
            raise TrackerError(
                f"--set {item!r}: no node {node!r} in the config ({', '.join(by_name)})"
            )
        spec = by_name[node]
        by_name[node] = replace(spec, parameters={**spec.parameters, param: yaml.safe_load(value)})
    return [by_name[s.name] for s in specs]


def specs_from_arguments(args: argparse.Namespace) -> list[NodeSpec]:
    """The nodes `cityar launch` starts: the config with the LOD choice, then the overrides
    (``--set store.lod=N`` wins over ``--lod``), then sim time; TrackerError on bad input."""
    specs = apply_overrides(with_store_lod(load_config(args.config), args.lod), args.set)
    return with_sim_time(specs) if args.use_sim_time else specs


def run(args: argparse.Namespace) -> int:
    try:
        specs = specs_from_arguments(args)
    except TrackerError as err:
        print(f"cityar launch: {err}", file=sys.stderr)
        return 2
    env = node_env(domain_id=args.domain_id, localhost_only=True if args.localhost else None)
    launcher = Launcher(specs, env)
    if args.dry_run:
        for spec in specs:
            print(" ".join(launcher.command(spec)))
        return 0
    return launcher.run()
