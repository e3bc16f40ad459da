"""The ``teleop`` command line. Parsing only: each command calls one function elsewhere.

Errors a user can cause (bad config, unknown scenario, bad endpoint, port in use) print one
line on stderr; every command exits with an :class:`ExitCode` (the README's table).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from zenoh_teleop.common.app.launcher import RunAborted
from zenoh_teleop.common.config import ConfigError, list_scenarios, load_scenario
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.transport.net import NetConfigError, NetError

DEFAULT_SCENARIO = "paper-experiment"


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"shipped scenario name or path to a TOML file (default: {DEFAULT_SCENARIO})",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config key with a TOML value, e.g. --set 'operator.f_op=[-5, 5, 10]'",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="run length (s): simulated time with --sim-time, else real time",
    )


def _add_session_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sid", default="default", help="session id shared by master, slave, link")
    p.add_argument("--out", type=Path, default=None, help="run folder (telemetry and reports)")
    p.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode")
    p.add_argument("--listen", action="append", default=[], help="Zenoh listen endpoint")
    p.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config (our keys on top)")
    p.add_argument(
        "--multicast", action="store_true", help="enable multicast scouting (off by default)"
    )


def _net(args: argparse.Namespace, mode: str | None = None) -> Any:
    from zenoh_teleop.common.transport.net import NetConfig

    return NetConfig(
        mode=mode or args.mode,
        listen=tuple(args.listen),
        connect=tuple(getattr(args, "connect", [])),
        multicast_scouting=bool(getattr(args, "multicast", False)),
        config_file=args.zenoh_config,
    )


class UsageError(Exception):
    """A command line argparse refused: :func:`main` prints it as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (``teleop <cmd>: <message> (see teleop <cmd> --help)``)
    instead of the whole usage; subcommand parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="teleop", description="Bilateral teleoperation with visual motion observers over Zenoh"
    )
    parser.add_argument("--version", action="version", version=f"teleop {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario (default: real time, distributed over Zenoh)")
    _add_scenario_args(run)
    run.add_argument(
        "--sim-time",
        action="store_true",
        help="one process, both nodes in lockstep on a simulated clock (fast, deterministic)",
    )
    run.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/<name>-<time>)"
    )
    run.add_argument(
        "--force",
        action="store_true",
        help="reuse a non-empty --out folder: its contents are deleted first",
    )
    run.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--view",
        action="store_true",
        help="also serve the Foxglove live view (teleop view) of the run, see --view-port",
    )
    run.add_argument(
        "--view-port", type=int, default=8765, help="live view WebSocket port (default 8765)"
    )
    run.add_argument(
        "--netns",
        action="store_true",
        help="Linux as root: each process on a network host of its own (a network namespace "
        "on a private bridged subnet), all torn down at the end",
    )
    from zenoh_teleop.common.app.operator_cli import add_run_operator_arguments

    add_run_operator_arguments(run)

    for role in ("master", "slave"):
        node = sub.add_parser(
            role, help=f"run the {role} node alone (one host of a distributed run)"
        )
        _add_scenario_args(node)
        _add_session_args(node)
        node.add_argument(
            "--direct",
            action="store_true",
            help="subscribe to the peer's own state key (a real network, no `teleop link`)",
        )
        node.add_argument(
            "--peer-wait",
            type=float,
            default=60.0,
            help="seconds to wait for the peer (default 60)",
        )
        if role == "master":
            from zenoh_teleop.common.app.operator_cli import add_master_operator_arguments

            add_master_operator_arguments(node)

    link = sub.add_parser("link", help="the link emulator (Zenoh relay with netem delays)")
    _add_scenario_args(link)
    _add_session_args(link)
    link.add_argument(
        "--tcp",
        action="append",
        default=[],
        metavar="LISTEN=TARGET",
        help="instead of the relay, a TCP proxy host:port=host:port between two Zenoh sessions "
        "(forward, client->target, gets the master->slave delay; connect the client side in "
        "client mode with the proxy as its only endpoint)",
    )
    link.add_argument(
        "--tcp-control",
        type=int,
        default=None,
        metavar="PORT",
        help="line-based control port on 127.0.0.1 for the TCP proxy: 'blackhole on', "
        "'blackhole off', 'stats' (0 = any free port, printed at start)",
    )

    human = sub.add_parser(
        "human", help="the scripted human tracker beside the slave arm ([human] of the scenario)"
    )
    _add_scenario_args(human)
    _add_session_args(human)

    operator = sub.add_parser(
        "operator", help="the operator's device process of a live session ([operator] live)"
    )
    from zenoh_teleop.common.app.operator_cli import add_operator_arguments

    add_operator_arguments(operator)
    _add_session_args(operator)

    engage = sub.add_parser(
        "engage",
        help="ask running nodes in hold to re-engage (through align); needed when "
        "[safety] auto_reengage = false",
    )
    engage.add_argument(
        "--run",
        type=Path,
        default=None,
        help="run folder of a `teleop run` in progress (reads its session.json: sid, endpoints)",
    )
    engage.add_argument(
        "--sid", default=None, help="session id (default: from --run, else 'default')"
    )
    engage.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode")
    engage.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint")
    engage.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config (e.g. secured)")
    engage.add_argument("--role", choices=("slave", "master", "both"), default="both")
    engage.add_argument(
        "--timeout", type=float, default=5.0, help="seconds to wait for the nodes (default 5)"
    )

    view = sub.add_parser(
        "view",
        help="a read-only observer serving a Foxglove live WebSocket (needs the view extra)",
    )
    view.add_argument(
        "--run", type=Path, default=None, help="run folder of a `teleop run` in progress"
    )
    view.add_argument("--sid", default=None, help="session id (default: from --run)")
    view.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode")
    view.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint")
    view.add_argument(
        "--zenoh-config", default=None, help="Zenoh JSON5 config (e.g. observer.json5, secured)"
    )
    view.add_argument("--host", default="127.0.0.1", help="WebSocket address (default 127.0.0.1)")
    view.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")

    router = sub.add_parser("router", help="a Zenoh router (there is no zenohd on PyPI)")
    router.add_argument(
        "--listen", action="append", default=[], help="endpoint, e.g. tcp/0.0.0.0:7447 (repeatable)"
    )
    router.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")

    from zenoh_teleop.common.app.secure_setup import add_secure_setup_arguments
    from zenoh_teleop.common.app.sweep import add_sweep_arguments

    add_secure_setup_arguments(
        sub.add_parser(
            "secure-setup",
            help="credentials, certificates and Zenoh configs for an authenticated, "
            "access-controlled session (router + master/slave/link/observer)",
        )
    )

    add_sweep_arguments(
        sub.add_parser("sweep", help="parallel simulated-time parameter sweep (resumes)")
    )

    sub.add_parser("scenarios", help="list the shipped scenarios")

    plot = sub.add_parser("plot", help="redraw a run's plots from its telemetry")
    plot.add_argument("run_dir", type=Path)
    plot.add_argument(
        "--compare",
        action="append",
        type=Path,
        default=[],
        metavar="RUN",
        help="arm runs with a human: draw RUN's tool path beside this one's (e.g. the same "
        "scenario with --set avoidance.enabled=false); repeatable",
    )

    export = sub.add_parser("export", help="export a run's telemetry to MCAP (opens in Foxglove)")
    export.add_argument("run_dir", type=Path, nargs="?", default=None)
    export.add_argument("--mcap", type=Path, default=None, help="output (default RUN_DIR/run.mcap)")
    export.add_argument(
        "--layout",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the Foxglove layout (3D, Image and Plot panels) to FILE",
    )

    bench = sub.add_parser("bench", help="benchmarks; prints JSON")
    bench.add_argument("--sim", action="store_true", help="simulated-time speed of paper-contact")
    bench.add_argument(
        "--transport",
        action="store_true",
        help="state-path latency vs bare Zenoh, decode after a sleep vs a spin, link delay "
        "accuracy, loop timing of teleop run",
    )
    bench.add_argument(
        "--sweep", action="store_true", help="sweep throughput (4 x 10 points of 30 s, all cores)"
    )
    bench.add_argument(
        "--camera",
        action="store_true",
        help="render/detect time per frame; teleop run loop timing with rendered vs analytic",
    )
    bench.add_argument(
        "--arm",
        action="store_true",
        help="the arm slave's tick and EKF cost; teleop run arm-contact loop timing at 1 kHz",
    )
    bench.add_argument(
        "--memory",
        action="store_true",
        help="RSS slope per process of a real-time teleop run of --seconds (use 300; Linux)",
    )
    bench.add_argument(
        "--operator",
        action="store_true",
        help="live operator: input-to-applied latency and feedback rate vs bare Zenoh",
    )
    bench.add_argument(
        "--view",
        action="store_true",
        help="live view: loop overruns with and without it and the image stream, "
        "state-to-WebSocket latency (needs the view extra)",
    )
    bench.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    bench.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="with --sweep: points/min on this Dask scheduler's first 1 and 2 workers vs the "
        "local pool",
    )
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.app.press_run import is_press
    from zenoh_teleop.common.record.run_claim import claim_run_dir
    from zenoh_teleop.common.record.run_folder import default_run_dir
    from zenoh_teleop.common.system.lifetime import StopSignals

    if args.operator is not None:  # a human drives the master: live operator input
        if args.sim_time:
            raise ConfigError("--operator needs real time: drop --sim-time")
        args.overrides = [*args.overrides, "operator.profile=live"]
    if args.view:  # before anything is started or created
        from zenoh_teleop.common.app.view import require_foxglove

        require_foxglove()
        if args.sim_time:
            raise ConfigError("--view needs real time: drop --sim-time")
        if args.netns:  # the view would listen in the console's namespace: no browser there
            raise ConfigError(
                "--view with --netns is not supported: the view would listen inside the "
                "run's network namespaces, out of a browser's reach"
            )
    if not 1 <= args.view_port <= 65535:
        raise ConfigError(f"--view-port {args.view_port}: must be in 1..65535")
    scenario = load_scenario(args.scenario, args.overrides, args.duration)
    if args.netns:
        from zenoh_teleop.common.system.netns import netns_available

        if args.sim_time:
            raise ConfigError("--netns needs real time (separate processes): drop --sim-time")
        ok, why = netns_available()
        if not ok:
            raise ConfigError(f"--netns: {why}")
    out = args.out if args.out is not None else default_run_dir(scenario.name)
    with claim_run_dir(out, force=args.force):
        if is_press(scenario):  # one process whatever the runtime: no master, no link
            from zenoh_teleop.common.app.press_run import run_press

            summary = run_press(scenario, out, plots=not args.no_plots)
        elif args.sim_time:
            from zenoh_teleop.common.app.run_simtime import run_simtime

            stop_signals = StopSignals()
            try:
                with stop_signals:
                    summary = run_simtime(
                        scenario, out, show_progress=not args.quiet, plots=not args.no_plots
                    )
            finally:
                stop_signals.restore()
        else:
            from zenoh_teleop.common.app.launcher import run_distributed
            from zenoh_teleop.common.app.operator_cli import run_foreground_operator

            summary = run_distributed(
                scenario,
                out,
                show_progress=not args.quiet,
                plots=not args.no_plots,
                foreground=run_foreground_operator(args),
                view_port=args.view_port if args.view else None,
                netns=args.netns,
            )
    for warning in summary.get("warnings") or []:
        print(f"teleop: warning: {warning}", file=sys.stderr)
    print(f"run folder: {out}")
    return _verdict_status(summary, live=args.operator is not None)


def _verdict_status(summary: dict[str, Any], live: bool = False) -> int:
    """Exit status of a finished run from its verdict (one line on stderr unless stable).

    A live session (``--operator``) ends when the person quits, usually before its stability
    can be judged: undetermined is then reported on stderr and in the summary, and exits 0.
    """
    verdict = summary.get("verdict", "stable" if summary["stable"] else "unstable")
    if verdict == "unstable":
        print(f"UNSTABLE: {summary.get('instability', '')}", file=sys.stderr)
        return ExitCode.UNSTABLE
    if verdict == "undetermined":
        print(f"UNDETERMINED: {summary.get('verdict_reason', '')}", file=sys.stderr)
        return ExitCode.OK if live else ExitCode.UNDETERMINED
    return ExitCode.OK


def _child_stop_flag() -> Any:
    """SIGINT/SIGTERM stop this process cleanly; so does its launcher's death (if any)."""
    from zenoh_teleop.common.runtime.realtime import StopFlag
    from zenoh_teleop.common.system.lifetime import die_with_parent, parent_pid_from_env

    stop = StopFlag()
    stop.install()
    die_with_parent(parent_pid_from_env())
    return stop


def _cmd_node(args: argparse.Namespace) -> int:
    if getattr(args, "operator", None) is not None:  # teleop master --operator BACKEND
        from zenoh_teleop.common.app.operator_cli import run_master_with_operator

        return run_master_with_operator(args, _net(args))
    from zenoh_teleop.common.app.roles import build_role
    from zenoh_teleop.common.runtime.realtime import NodeProcessOptions, run_node_process

    scenario = load_scenario(args.scenario, args.overrides, args.duration)
    out = args.out if args.out is not None else Path("runs") / f"{scenario.name}-{args.sid}"
    stop = _child_stop_flag()
    opts = NodeProcessOptions(
        role=args.command,
        sid=args.sid,
        out_dir=out,
        net=_net(args),
        via_link=not args.direct,
        peer_wait_s=args.peer_wait,
        stream_hz=scenario.camera.stream_hz,
    )
    status = run_node_process(scenario, opts, build_role, stop)
    if status == ExitCode.NO_PEER:
        print(
            f"teleop {args.command}: the peer never appeared (see {out}/telemetry)", file=sys.stderr
        )
    return status


def _cmd_link(args: argparse.Namespace) -> int:
    from zenoh_teleop.netem.link_spec import link_specs

    scenario = load_scenario(args.scenario, args.overrides, args.duration)
    out = args.out if args.out is not None else Path("runs") / f"{scenario.name}-{args.sid}"
    stop = _child_stop_flag()
    specs = link_specs(scenario)
    if args.tcp:
        from zenoh_teleop.netem.tcp_proxy import parse_route, run_tcp_proxy

        routes = [parse_route(r) for r in args.tcp]

        def ready(proxies: Any, control: Any) -> None:
            ports = ", ".join(str(p.bound_port) for p in proxies)
            where = f", control port {control.bound_port}" if control is not None else ""
            print(f"teleop link: TCP proxy listening on {ports}{where}", flush=True)

        run_tcp_proxy(
            routes,
            specs["m2s"],
            specs["s2m"],
            scenario.run.seed,
            stop,
            control_port=args.tcp_control,
            on_ready=ready,
        )
        return ExitCode.OK
    from zenoh_teleop.common.runtime.realtime import tune_for_real_time
    from zenoh_teleop.common.transport.net import open_session
    from zenoh_teleop.netem.relay import run_link_process

    tune_for_real_time()
    round_trip = scenario.link.m2s_delay_s + scenario.link.s2m_delay_s
    session = open_session(_net(args), round_trip)
    try:
        return run_link_process(
            session, args.sid, specs, scenario.run.seed, out / "telemetry" / "link.json", stop
        )
    finally:
        session.close()


def _cmd_human(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.runtime.human_process import run_human_process
    from zenoh_teleop.common.transport.net import open_session

    scenario = load_scenario(args.scenario, args.overrides, args.duration)
    out = args.out if args.out is not None else Path("runs") / f"{scenario.name}-{args.sid}"
    stop = _child_stop_flag()
    session = open_session(_net(args))
    try:
        return run_human_process(
            scenario, session, args.sid, out / "telemetry" / "human.json", stop
        )
    finally:
        session.close()


def _cmd_engage(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.transport.commands import encode_command
    from zenoh_teleop.common.transport.net import command_key, open_session, put_when_matched

    sid, connect = args.sid, list(args.connect)
    if args.run is not None:
        info = _read_session_file(args.run)
        sid = sid or info["sid"]
        connect = connect or list(info["endpoints"].values())
    args.connect, args.listen = connect, []
    roles = ("master", "slave") if args.role == "both" else (args.role,)
    with open_session(_net(args)) as session:
        missing = [
            role
            for role in roles
            if not put_when_matched(
                session, command_key(sid or "default", role), encode_command("engage"), args.timeout
            )
        ]
    if missing:
        print(
            f"teleop engage: no {' or '.join(missing)} node of session {sid or 'default'!r} "
            f"listened within {args.timeout} s (check --sid and --connect)",
            file=sys.stderr,
        )
        return ExitCode.NO_PEER
    print(f"teleop engage: sent to {', '.join(roles)}")
    return ExitCode.OK


def _read_session_file(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "session.json"
    try:
        info = json.loads(path.read_text())
        if isinstance(info["sid"], str) and isinstance(info["endpoints"], dict):
            return dict(info)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--run: cannot read {path}: {exc}") from exc
    raise ConfigError(f"--run: {path} has no sid/endpoints")


def _cmd_view(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.app.view import ViewTarget, require_foxglove, run_view, target_from_run

    require_foxglove()
    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port {args.port}: must be in 0..65535")
    args.listen = []
    net = _net(args)
    if args.run is not None:
        target = target_from_run(args.run, net)
        if args.sid is not None:
            target = ViewTarget(args.sid, target.net, target.scenario)
    else:
        target = ViewTarget(args.sid or "default", net)
    stop = _child_stop_flag()

    def ready(url: str) -> None:
        print(f"teleop view: session {target.sid!r} on {url} (Ctrl-C to stop)", flush=True)

    return run_view(target, args.host, args.port, stop, ready)


def _cmd_router(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.runtime.realtime import StopFlag
    from zenoh_teleop.common.transport.net import NetConfig, open_session

    # with a config file and no --listen, the file's endpoints stand
    default_listen = [] if args.zenoh_config else ["tcp/0.0.0.0:7447"]
    net = NetConfig(
        mode="router",
        listen=tuple(args.listen or default_listen),
        config_file=args.zenoh_config,
    )
    stop = StopFlag()
    stop.install()
    session = open_session(net)
    where = ", ".join(net.listen) or f"the endpoints of {args.zenoh_config}"
    print(f"teleop router: listening on {where} (Ctrl-C to stop)", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return ExitCode.OK


def _check_run_dir(command: str, run_dir: Path) -> None:
    if not run_dir.is_dir():
        raise ConfigError(f"{command}: {run_dir} is not a run folder (no such folder)")


def _cmd_plot(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.app.press_run import plot_press_run
    from zenoh_teleop.common.record.plots import plot_run
    from zenoh_teleop.common.record.telemetry import TelemetryError

    _check_run_dir("teleop plot", args.run_dir)
    press = (args.run_dir / "telemetry" / "arm.msgpack").exists()
    try:
        for other in args.compare:
            _check_run_dir("teleop plot --compare", other)
        paths = plot_press_run(args.run_dir) if press else plot_run(args.run_dir, args.compare)
    except (TelemetryError, OSError, KeyError, ValueError) as exc:
        print(f"teleop plot: cannot plot {args.run_dir}: {_one_line(exc)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    for path in paths:
        print(path)
    return ExitCode.OK


def _cmd_export(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.record.telemetry import TelemetryError, export_mcap
    from zenoh_teleop.common.system.disk import is_disk_full

    if args.layout is not None:
        from zenoh_teleop.common.app.view import require_foxglove

        require_foxglove()
        from zenoh_teleop.common.record.foxglove_export import layout

        try:
            args.layout.write_text(layout().to_json() + "\n")
        except OSError as exc:
            if is_disk_full(exc):
                raise
            print(f"teleop export: cannot write {args.layout}: {_reason(exc)}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        print(args.layout)
        if args.run_dir is None:
            return ExitCode.OK
    if args.run_dir is None:
        raise ConfigError("teleop export: give a RUN_DIR, --layout FILE, or both")
    _check_run_dir("teleop export", args.run_dir)
    logs = {path.stem: path for path in sorted((args.run_dir / "telemetry").glob("*.msgpack"))}
    if not logs:
        print(f"teleop export: no telemetry/*.msgpack in {args.run_dir}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    out = args.mcap if args.mcap is not None else args.run_dir / "run.mcap"
    try:
        try:
            typed = _typed_export(args.run_dir, logs, out)
            if not typed:
                export_mcap(logs, out)
        except BaseException:  # whatever stopped it (Ctrl-C too): no half-written file
            out.unlink(missing_ok=True)
            raise
    except OSError as exc:
        if is_disk_full(exc):
            raise
        path = exc.filename if exc.filename is not None else out
        print(f"teleop export: cannot write {path}: {_reason(exc)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except (TelemetryError, KeyError, ValueError, TypeError, IndexError) as exc:
        print(f"teleop export: cannot export {args.run_dir}: {_one_line(exc)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    print(out)
    return ExitCode.OK


def _reason(exc: OSError) -> str:
    """The OS's reason without the path (``No such file or directory``)."""
    return exc.strerror or _one_line(exc)


def _typed_export(run_dir: Path, logs: dict[str, Path], out: Path) -> bool:
    """The typed export (foxglove schemas) if foxglove-sdk is installed; else a note on
    stderr and False (the JSON rows alone are written)."""
    from zenoh_teleop.common.app.view import (
        EXTRA_HINT,
        ViewUnavailable,
        camera_models,
        require_foxglove,
    )

    try:
        require_foxglove()
    except ViewUnavailable:
        print(
            f"teleop export: telemetry rows only (JSON); typed 3D/Image channels: {EXTRA_HINT}",
            file=sys.stderr,
        )
        return False
    from zenoh_teleop.common.record.foxglove_export import export_typed_mcap

    config = run_dir / "config.toml"
    scenario = load_scenario(str(config)) if config.exists() else None
    cameras = camera_models(scenario) if scenario is not None else None
    arm = scenario is not None and scenario.robot.slave == "arm"
    export_typed_mcap(run_dir, logs, out, cameras, arm_slave=arm)
    return True


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _check_bench_seconds(seconds: float) -> None:
    """``--seconds`` becomes the benchmarks' run durations: the range of ``run.duration_s``."""
    import dataclasses

    from zenoh_teleop.common.config.sections import RunConfig
    from zenoh_teleop.common.math.checks import in_range, range_text

    meta = next(f.metadata for f in dataclasses.fields(RunConfig) if f.name == "duration_s")
    lo, hi = meta["lo"], meta["hi"]
    if not in_range(seconds, lo, hi):
        raise ConfigError(f"--seconds {seconds!r}: must be a finite number in {range_text(lo, hi)}")


def _cmd_bench(args: argparse.Namespace) -> int:
    from zenoh_teleop.common.app.bench import run_benchmarks

    _check_bench_seconds(args.seconds)  # before any benchmark runs
    if args.memory:  # minutes of real time: only on request, never part of "all"
        from zenoh_teleop.common.app.bench_memory import bench_memory

        print(json.dumps({"memory": bench_memory(args.seconds)}, indent=2))
        return ExitCode.OK
    if args.view:  # two real-time runs with a client; not part of "all benchmarks"
        from zenoh_teleop.common.app.bench_view import bench_view
        from zenoh_teleop.common.app.view import require_foxglove

        require_foxglove()
        print(json.dumps({"view": bench_view(args.seconds)}, indent=2))
        return ExitCode.OK
    if args.operator:  # its own run of master, slave and link; not part of "all benchmarks"
        from zenoh_teleop.common.app.bench_operator import bench_operator

        print(json.dumps({"operator": bench_operator(min(args.seconds, 60.0))}, indent=2))
        return ExitCode.OK

    report = run_benchmarks(
        sim=args.sim,
        transport=args.transport,
        sweep=args.sweep,
        camera=args.camera,
        arm=args.arm,
        seconds=args.seconds,
        scheduler=args.scheduler,
    )
    print(json.dumps(report, indent=2))
    return ExitCode.OK


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("zenoh-teleop")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _unknown_command(parser: argparse.ArgumentParser, argv: Sequence[str]) -> str | None:
    """A "did you mean" line when the first word is no command (argparse only lists them)."""
    import difflib

    words = [a for a in argv if not a.startswith("-")]
    if not words or not argv or argv[0].startswith("-"):
        return None
    choices = sorted(next(a for a in parser._actions if a.dest == "command").choices or {})
    if words[0] in choices:
        return None
    close = difflib.get_close_matches(words[0], choices, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; commands: {', '.join(choices)}"
    return f"teleop: unknown command {words[0]!r}{hint}"


def main(argv: Sequence[str] | None = None) -> int:
    from zenoh_teleop.common.record.run_claim import RunFolderError
    from zenoh_teleop.common.system.disk import DiskFull, is_disk_full

    parser = _parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    unknown = _unknown_command(parser, argv)
    if unknown is not None:
        print(unknown, file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return ExitCode.BAD_INPUT
    args.argv = argv
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command in ("master", "slave"):
            return _cmd_node(args)
        if args.command == "link":
            return _cmd_link(args)
        if args.command == "router":
            return _cmd_router(args)
        if args.command == "view":
            return _cmd_view(args)
        if args.command == "engage":
            return _cmd_engage(args)
        if args.command == "human":
            return _cmd_human(args)
        if args.command == "operator":
            from zenoh_teleop.common.app.operator_cli import run_operator_command

            return run_operator_command(args, _net(args))
        if args.command == "scenarios":
            for name in list_scenarios():
                print(name)
            return ExitCode.OK
        if args.command == "plot":
            return _cmd_plot(args)
        if args.command == "bench":
            return _cmd_bench(args)
        if args.command == "export":
            return _cmd_export(args)
        if args.command == "secure-setup":
            from zenoh_teleop.common.app.secure_setup import run_secure_setup_command

            return run_secure_setup_command(args)
        if args.command == "sweep":
            from zenoh_teleop.common.app.sweep import run_sweep_command

            return run_sweep_command(args)
    except (NetError, NetConfigError) as exc:
        print(f"teleop: network error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except RunFolderError as exc:
        print(f"teleop: run folder: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except ConfigError as exc:
        print(f"teleop: config error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except DiskFull as exc:
        return _disk_full(exc.where, exc)
    except RunAborted as exc:
        print(f"teleop: run aborted: {exc}", file=sys.stderr)
        return ExitCode.ABORTED
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        return _disk_full(Path(exc.filename or "."), None)
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    raise AssertionError(args.command)  # argparse guarantees a known command


def _disk_full(where: Path, exc: Any) -> int:
    """One line (and the summary, when it could not be written) for a full disk."""
    print(f"teleop: disk full: no space left on the device of {where}", file=sys.stderr)
    summary = getattr(exc, "summary", None)
    if summary is not None and not exc.summary_written:
        from zenoh_teleop.common.record.json_file import to_json_ready

        print(json.dumps(to_json_ready(summary)), file=sys.stderr)
    return ExitCode.DISK_FULL


if __name__ == "__main__":
    sys.exit(main())
