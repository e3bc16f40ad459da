"""``teleop run``: master, slave and link as separate OS processes over Zenoh.

The launcher picks free loopback ports (with ``--netns``: one network host per process, see
:mod:`common.system.netns`) and starts the three processes (``teleop master``,
``teleop slave``, ``teleop link``) in peer mode with explicit endpoints, a full mesh, no
router and no multicast: master listens; slave listens and connects to master; link listens
and connects to both; the launcher's own session connects to all three. It waits for their
liveliness tokens, shows a progress line from their low-rate status messages, and when the
nodes finish it stops the link, merges every process's telemetry and report into one
``summary.json`` and draws the plots.

If a child dies, the others are stopped, the summary records which one and why
(``aborted``), and :class:`RunAborted` is raised. Ctrl-C, SIGTERM and SIGHUP stop all
children cleanly, with a summary; the children die with the launcher however it dies
(:mod:`common.system.lifetime`). A full disk raises :class:`~common.system.disk.DiskFull`.
Each child has its own session (process group) and its output in ``logs/<role>.log``.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import zenoh

from zenoh_teleop.common.config import ConfigError, Scenario
from zenoh_teleop.common.record.progress import ProgressBar
from zenoh_teleop.common.record.run_folder import prepare_run_dir, write_summary
from zenoh_teleop.common.record.summary import build_summary
from zenoh_teleop.common.record.telemetry import TelemetryLog, read_telemetry
from zenoh_teleop.common.runtime.realtime import status_key
from zenoh_teleop.common.system.disk import DiskFull, is_disk_full, low_on_space
from zenoh_teleop.common.system.lifetime import PARENT_ENV, StopSignals, interrupt_reason
from zenoh_teleop.common.system.netns import NetnsError, NetnsTopology, entered
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    NetConfig,
    free_tcp_port,
    open_session,
)

ROLES = ("master", "slave", "link")
HELPERS = ("link", "human")  # processes that must outlive the nodes: their exit aborts a run


def teleop_command() -> list[str]:
    """The argv prefix that runs ``teleop`` in a child process of this interpreter.

    ``-P`` keeps the child's current folder off ``sys.path``, so a folder holding packages of
    its own (a ``common/`` or a ``zenoh_teleop/``) cannot shadow the installed ones.
    """
    return [sys.executable, "-P", "-m", "zenoh_teleop.common.app.cli"]


def roles_of(scenario: Scenario) -> tuple[str, ...]:
    """The processes a run starts: the nodes, the link, and the human tracker if scripted."""
    return (*ROLES, "human") if scenario.human.source == "scripted" else ROLES


STARTUP_TIMEOUT_S = 60.0
# teleop run --operator: (session, sid, stop Event) -> why it ended, run in the foreground
Foreground = Callable[[zenoh.Session, str, threading.Event], str]
STOP_TIMEOUT_S = 10.0
CONSOLE_HOST = "console"  # --netns: the host of the launcher's own session
NETNS_PORT = 7447  # --netns: every host has an address of its own, so one port serves all


class RunAborted(RuntimeError):
    """A distributed run ended early; the message says which process and why."""

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.summary = summary


class _Statuses:
    """Latest JSON status per role, fed by a Zenoh subscriber (callback thread)."""

    def __init__(self, session: zenoh.Session, sid: str) -> None:
        self._lock = threading.Lock()
        self.latest: dict[str, dict[str, Any]] = {}
        self._sub = session.declare_subscriber(status_key(sid, "*"), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(data, dict) and isinstance(data.get("role"), str):
            with self._lock:
                self.latest[data["role"]] = data

    def snapshot(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return dict(self.latest)

    def close(self) -> None:
        self._sub.undeclare()


def _child_commands(
    config_path: Path, out: Path, sid: str, endpoints: dict[str, str]
) -> dict[str, list[str]]:
    """The command of every process in ``endpoints`` (each listens on its own endpoint)."""
    ep = endpoints.__getitem__
    base = teleop_command()
    common_args = [str(config_path), "--sid", sid, "--out", str(out)]
    commands = {
        "master": [*base, "master", *common_args, "--listen", ep("master")],
        "slave": [*base, "slave", *common_args, "--listen", ep("slave"), "--connect", ep("master")],
        "link": [
            *base,
            "link",
            *common_args,
            "--listen",
            ep("link"),
            "--connect",
            ep("master"),
            "--connect",
            ep("slave"),
        ],
    }
    if "human" in endpoints:
        commands["human"] = [
            *base, "human", *common_args, "--listen", ep("human"), "--connect", ep("slave")
        ]  # fmt: skip
    return commands


def _start(cmd: list[str], log: IO[bytes]) -> subprocess.Popen[bytes]:
    # one BLAS thread: the nodes' small matrices gain nothing from more, and spare threads
    # spinning on 2 shared cores cost the 500-1000 Hz loops their deadlines
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())})
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env=env,
    )


def _stop(procs: dict[str, subprocess.Popen[bytes]], roles: tuple[str, ...]) -> None:
    """SIGTERM the given children's process groups, then SIGKILL whatever is left."""
    for role in roles:
        p = procs.get(role)
        if p is not None and p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for role in roles:
        p = procs.get(role)
        if p is None:
            continue
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        text = []
    return " | ".join(text[-lines:]) or "(its log is empty)"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    except (OSError, ValueError):
        return {}


def _status_line(statuses: dict[str, dict[str, Any]]) -> str:
    m, s = statuses.get("master", {}), statuses.get("slave", {})
    parts = []
    if "t" in m:
        parts.append(f"t={m['t']:6.1f} s")
    d_m2s, d_s2m = s.get("peer_delay_ms"), m.get("peer_delay_ms")
    if d_m2s is not None and d_s2m is not None:
        parts.append(f"delay m2s {d_m2s:4.0f} ms s2m {d_s2m:4.0f} ms")
    if "p_co" in m and "p_co" in s:
        err = sum((a - b) ** 2 for a, b in zip(m["p_co"], s["p_co"], strict=True)) ** 0.5
        parts.append(f"|p_m - p_s| {100 * err:5.1f} cm")
    return "  ".join(parts)


def _same_host(_role: str, argv: list[str]) -> list[str]:
    return argv


@contextlib.contextmanager
def _netns_topology(hosts: tuple[str, ...]) -> Iterator[NetnsTopology]:
    """The hosts of ``teleop run --netns``; a failure to build them is a ConfigError (exit 2)."""
    topology = NetnsTopology(hosts)
    try:
        topology.__enter__()
    except NetnsError as exc:
        raise ConfigError(f"--netns: cannot build the network hosts: {exc}") from None
    try:
        yield topology
    finally:
        topology.close()


def run_distributed(
    scenario: Scenario,
    out: Path,
    show_progress: bool = True,
    plots: bool = True,
    foreground: Foreground | None = None,
    view_port: int | None = None,
    netns: bool = False,
) -> dict[str, Any]:
    """Run a scenario in real time as three processes; returns the merged summary.

    ``view_port``: also start ``teleop view`` on that port (an observer: its exit never
    aborts the run; its output in ``logs/view.log``; on this launcher's host).

    ``netns`` (``teleop run --netns``, Linux as root): each process on a network host of its
    own (:class:`~common.system.netns.NetnsTopology`), this launcher's session on one more
    (``console``); every host listens on port :data:`NETNS_PORT` of its own address.

    ``foreground`` (``teleop run --operator``): run in this process's terminal instead of the
    progress line once every process is ready, until it returns (the operator quits) or a node
    ends; then stop everything (see :mod:`zenoh_teleop.common.app.foreground`)."""
    prepare_run_dir(out, scenario)
    (out / "logs").mkdir(exist_ok=True)
    sid = f"run{secrets.token_hex(4)}"
    roles = roles_of(scenario)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    observers: dict[str, subprocess.Popen[bytes]] = {}  # not supervised: the run goes on
    exit_codes: dict[str, int | None] = {}
    aborted = ""
    show = show_progress and foreground is None
    bar = ProgressBar(f"{scenario.name} (real time)") if show else None
    stop_signals = StopSignals()
    try:
        with stop_signals, contextlib.ExitStack() as hosts:
            if netns:  # one network host per process, and one for this launcher's session
                topology = hosts.enter_context(_netns_topology((*roles, CONSOLE_HOST)))
                endpoints = {r: f"tcp/{topology.address(r)}:{NETNS_PORT}" for r in roles}
                hosts.enter_context(entered(topology.netns(CONSOLE_HOST)))
                wrap: Callable[[str, list[str]], list[str]] = topology.exec_args
            else:
                endpoints = {r: f"tcp/127.0.0.1:{free_tcp_port()}" for r in roles}
                wrap = _same_host
            commands = _child_commands(out / "config.toml", out, sid, endpoints)
            # what `teleop engage --run OUT` (or any other tool) needs to join the session
            session_info = {"sid": sid, "endpoints": endpoints}
            (out / "session.json").write_text(json.dumps(session_info) + "\n")
            net = NetConfig(connect=tuple(endpoints.values()))
            session = hosts.enter_context(
                open_session(net, scenario.link.m2s_delay_s + scenario.link.s2m_delay_s)
            )
            watch = LivelinessWatch(session, sid)
            hosts.callback(watch.close)
            statuses = _Statuses(session, sid)
            hosts.callback(statuses.close)
            hosts.callback(_stop, procs, roles)  # first out: children stop before the hosts go
            for role in roles:
                with open(out / "logs" / f"{role}.log", "wb") as log:
                    procs[role] = _start(wrap(role, commands[role]), log)
            if view_port is not None:
                view_cmd = [*teleop_command(), "view", "--run", str(out), "--port", str(view_port)]
                with open(out / "logs" / "view.log", "wb") as log:
                    observers["view"] = _start(view_cmd, log)
                hosts.callback(_stop, observers, ("view",))
            try:
                if foreground is None:
                    aborted = _supervise(scenario, out, procs, watch, statuses, bar)
                else:
                    from zenoh_teleop.common.app.foreground import run_foreground

                    aborted = run_foreground(
                        foreground, session, sid, procs, watch, out, STARTUP_TIMEOUT_S
                    )
            except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP (lifetime.Terminated)
                aborted = interrupt_reason(exc)
    except KeyboardInterrupt as exc:  # before the children started
        aborted = interrupt_reason(exc)
    finally:
        _stop(procs, roles)
        _stop(observers, tuple(observers))
        exit_codes = {role: p.returncode for role, p in procs.items()}
        if bar is not None:
            bar.close()
    try:
        summary = merge_summary(scenario, out, exit_codes, aborted)
        view = observers.get("view")
        if view is not None and view.returncode != 0:  # e.g. its port was taken
            view_log = out / "logs" / "view.log"
            summary.setdefault("warnings", []).append(
                f"the live view exited with code {view.returncode}: {_tail(view_log, 1)}"
            )
        _write_summary_or_disk_full(out, summary, aborted)
        if plots and summary.get("has_telemetry"):
            from zenoh_teleop.common.record.plots import plot_run

            plot_run(out)
    finally:
        stop_signals.restore()
    if aborted:
        raise RunAborted(aborted, summary)
    return summary


def _write_summary_or_disk_full(out: Path, summary: dict[str, Any], aborted: str) -> None:
    """``summary.json``; :class:`DiskFull` if it does not fit, or if the run ended for want of
    space (the summary then written)."""
    try:
        write_summary(out, summary)
    except OSError as exc:
        if is_disk_full(exc):
            raise DiskFull(out, summary, written=False) from None
        raise
    if aborted and low_on_space(out):
        raise DiskFull(out, summary, written=True)


def _supervise(
    scenario: Scenario,
    out: Path,
    procs: dict[str, subprocess.Popen[bytes]],
    watch: LivelinessWatch,
    statuses: _Statuses,
    bar: ProgressBar | None,
) -> str:
    """Wait for readiness, then for the nodes to finish; returns why the run aborted, or ''."""
    started = time.monotonic()
    ready = False
    while True:
        for role, p in procs.items():
            rc = p.poll()
            if rc is None:
                continue
            if role in HELPERS or rc != 0 or not ready:
                return (
                    f"{role} process died (exit code {rc}) — see {out / 'logs' / (role + '.log')}: "
                    f"{_tail(out / 'logs' / (role + '.log'))}"
                )
        if not ready:
            ready = watch.wait_for(procs, 0.2)
            if not ready and time.monotonic() - started > STARTUP_TIMEOUT_S:
                missing = ", ".join(sorted(set(procs) - watch.alive()))
                return f"processes not ready after {STARTUP_TIMEOUT_S:.0f} s: {missing}"
            continue
        if procs["master"].poll() is not None and procs["slave"].poll() is not None:
            if bar is not None:
                total = scenario.run.duration_s
                bar.update(total, total, _status_line(statuses.snapshot()))
            return ""
        if bar is not None:
            snap = statuses.snapshot()
            t = snap.get("master", {}).get("t", 0.0)
            bar.update(t, scenario.run.duration_s, _status_line(snap))
        # a node that finishes early (unstable) ends the run: do not wait for the other
        for role in ("master", "slave"):
            rc = procs[role].poll()
            if rc is not None:
                other = "slave" if role == "master" else "master"
                _wait_or_stop(procs[other], 5.0)
        time.sleep(0.2)  # UI refresh period of the progress line


def _wait_or_stop(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=STOP_TIMEOUT_S)


def _load_log(path: Path) -> TelemetryLog | None:
    if not path.exists():
        return None
    log = read_telemetry(path)
    if "t" not in log.columns or len(log.columns["t"]) < 2:
        return None
    return log


def merge_summary(
    scenario: Scenario, out: Path, exit_codes: dict[str, int | None], aborted: str
) -> dict[str, Any]:
    """One summary from the nodes' telemetry and reports and the link's report."""
    tele = out / "telemetry"
    reports = {role: _read_json(tele / f"{role}.json") for role in roles_of(scenario)}
    logs = {role: _load_log(tele / f"{role}.msgpack") for role in ("master", "slave")}
    processes = {
        role: {"exit_code": exit_codes.get(role), "exit": reports[role].get("exit", "no report")}
        for role in reports
    }
    node_stable = all(reports[r].get("stable", True) for r in ("master", "slave"))
    instability = "; ".join(
        f"{r}: {reports[r]['instability']}"
        for r in ("master", "slave")
        if reports[r].get("instability")
    )
    link_summary: dict[str, Any] = {}
    for direction, receiver, sender in (("m2s", "slave", "master"), ("s2m", "master", "slave")):
        counters = reports["link"].get(direction, {}).get("counters", {})
        corrected = reports[receiver].get("peer_delay_corrected_ms")
        raw = reports[receiver].get("peer_delay_ms", {})
        link_summary[direction] = {
            "sent": reports[sender].get("counters", {}).get("sent"),
            "delivered": counters.get("delivered"),
            "dropped": reports["link"].get(direction, {}).get("dropped"),
            "received": reports[receiver].get("counters", {}).get("received"),
            # corrected by the receiver's estimate of the sender's clock offset, where it had one
            "delay_ms": corrected or raw,
            "offset_corrected": bool(corrected),
            "delay_ms_raw": raw,
            "relay_timing_error_ms": reports["link"].get(direction, {}).get("timing_error_ms"),
        }
    loop = {r: reports[r].get("loop", {}) for r in ("master", "slave")}
    rejected = {r: reports[r].get("rejected_total", 0) for r in ("master", "slave")}
    extra = {
        "processes": processes,
        "aborted": aborted or None,
        "rejections": {r: reports[r].get("rejections", {}) for r in ("master", "slave")},
        "has_telemetry": all(log is not None for log in logs.values()),
        "warnings": sorted(
            {w for r in ("master", "slave") for w in reports[r].get("warnings", [])}
        ),
        "link_losses": {r: reports[r].get("link_losses") for r in ("master", "slave")},
        # each node's estimate of its peer's clock minus its own (ms), NTP-style over Zenoh
        "clock_offset": {r: reports[r].get("clock") for r in ("master", "slave")},
        "sid": reports["master"].get("sid"),
    }
    master_log, slave_log = logs["master"], logs["slave"]
    if master_log is None or slave_log is None:
        return {
            "summary_version": 1,
            "scenario": scenario.name,
            "runtime": "realtime",
            "stable": False,
            "instability": instability or "no telemetry",
            "link": link_summary,
            "loop": loop,
            "rejected_messages": rejected,
            **extra,
        }
    return build_summary(
        scenario,
        "realtime",
        {"master": master_log, "slave": slave_log},
        stable=node_stable and not aborted,
        instability=instability,
        link=link_summary,
        loop=loop,
        rejected=rejected,
        extra=extra,
        time_key="wall",
    )
