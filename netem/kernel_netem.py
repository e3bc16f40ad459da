"""Real Linux ``tc netem`` on a veth pair between two network namespaces this module creates.

:class:`NetnsPair` makes namespaces A and B, a veth pair ``veth-a`` (in A) <-> ``veth-b`` (in B)
with ``192.0.2.1/24`` and ``192.0.2.2/24`` (TEST-NET-1: these addresses exist only inside the two
namespaces; nothing is routed off the machine and the root namespace is never touched), and a
netem qdisc on each egress: ``a_to_b`` on ``veth-a``, ``b_to_a`` on ``veth-b``. Processes run
inside with :meth:`NetnsPair.exec_args`. Everything is deleted on exit (deleting a namespace
deletes its end of the veth, and the other end with it).

:func:`tc_netem_args` maps a :class:`netem.policy.LinkDirectionSpec` onto ``tc-netem(8)``:
``delay D [J [C%]] [distribution normal|pareto|paretonormal]`` (``uniform`` is netem's default
with jitter, so no keyword), ``loss random P%`` or ``loss gemodel p r 1-h 1-k``, ``duplicate P%``,
``reorder P% gap G``, ``rate Rbit`` and ``limit N`` (queue_limit; netem counts every packet it
holds, see zenoh_teleop.netem.policy). Times are written in microseconds, the resolution tc keeps.
``preserve_order`` with jitter adds a ``pfifo`` child (:func:`tc_netem_commands`), the remedy
``tc-netem(8)`` gives for jitter reordering. tc refuses a ``distribution`` without both delay and
jitter, and ``reorder`` without delay; :class:`KernelSpecError` says so before tc does.

:func:`netem_available` tells whether this host can do it at all: Linux, root, ``ip`` and ``tc``
on PATH, and a netem qdisc accepted on ``lo`` in a throwaway namespace. This workplace's kernel
has no netem (``Error: Specified qdisc kind is unknown.``), so tests skip with that reason.

Units: seconds and probabilities in [0, 1] in the API (as LinkDirectionSpec); tc gets ``us``,
``%`` and ``bit`` (per second).
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import secrets
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.system.commands import Runner, first_line, run_command
from zenoh_teleop.netem.policy import LinkDirectionSpec

DEFAULT_SUBNET = "192.0.2.0/24"  # TEST-NET-1 (RFC 5737): never a real host
DEV_A = "veth-a"
DEV_B = "veth-b"
_NS_NAME_MAX = 32


class KernelNetemError(RuntimeError):
    """A command of the kernel netem helper failed; ``str()`` names it and tc/ip's message."""


class KernelSpecError(ConfigError):
    """A LinkDirectionSpec cannot be expressed as ``tc netem`` arguments."""


def _probe_netns_name() -> str:
    return f"ztprobe-{os.getpid()}-{secrets.token_hex(3)}"


def netem_available(
    runner: Runner = run_command,
    *,
    is_root: Callable[[], bool] = lambda: os.geteuid() == 0,
    which: Callable[[str], str | None] = shutil.which,
    platform: str = sys.platform,
) -> tuple[bool, str]:
    """``(True, "kernel netem available")`` or ``(False, "kernel netem unavailable: <why>")``.

    Checks, in order: Linux; root (ip netns and tc need CAP_NET_ADMIN); ``ip`` and ``tc`` on
    PATH; a throwaway namespace can be made; the kernel accepts ``netem`` on its ``lo``. The
    namespace is deleted again. The keyword arguments are for tests.
    """

    def unavailable(reason: str) -> tuple[bool, str]:
        return False, f"kernel netem unavailable: {reason}"

    if not platform.startswith("linux"):
        return unavailable(f"not Linux (platform {platform!r})")
    if not is_root():
        return unavailable("not root (ip netns and tc need CAP_NET_ADMIN)")
    for tool in ("ip", "tc"):
        if which(tool) is None:
            return unavailable(f"{tool!r} not found on PATH (Debian package iproute2)")
    ns = _probe_netns_name()
    try:
        made = runner(["ip", "netns", "add", ns])
    except (OSError, subprocess.SubprocessError) as exc:
        return unavailable(f"cannot run ip: {exc}")
    if made.returncode != 0:
        return unavailable(f"cannot create a network namespace ({first_line(made.stderr)})")
    try:
        probe = runner(
            ["tc", "-n", ns, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"]
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return unavailable(f"cannot run tc: {exc}")
    finally:
        runner(["ip", "netns", "delete", ns])
    if probe.returncode != 0:
        detail = first_line(probe.stderr) or f"exit status {probe.returncode}"
        if "unknown" in detail.lower():
            return unavailable(f"this kernel has no netem qdisc (tc: {detail})")
        return unavailable(f"tc refused a netem qdisc (tc: {detail})")
    return True, "kernel netem available"


# --- pure command construction ----------------------------------------------------------------


def _us(seconds: float) -> str:
    return f"{round(seconds * 1e6)}us"


def _pct(probability: float) -> str:
    text = f"{probability * 100.0:.6f}".rstrip("0").rstrip(".")
    return f"{text}%"


def tc_netem_args(
    dev: str, spec: LinkDirectionSpec, *, netns: str | None = None, handle: str = "1:"
) -> list[str]:
    """``tc [-n NETNS] qdisc replace dev DEV root handle HANDLE netem ...`` for ``spec``.

    Pure: builds the argument list only. Raises KernelSpecError for what tc would refuse.

    Examples
    --------
    >>> tc_netem_args("veth-a", LinkDirectionSpec(delay_s=0.54, jitter_s=0.01))
    ... # doctest: +NORMALIZE_WHITESPACE
    ['tc', 'qdisc', 'replace', 'dev', 'veth-a', 'root', 'handle', '1:', 'netem',
     'delay', '540000us', '10000us', 'distribution', 'normal']
    """
    if not dev or any(c.isspace() for c in dev) or "/" in dev or len(dev) > 15:
        raise KernelSpecError(f"dev={dev!r} is not an interface name (1-15 chars, no / or spaces)")
    args = ["tc", *(("-n", netns) if netns is not None else ()), "qdisc", "replace", "dev", dev]
    args += ["root", "handle", handle, "netem"]
    delay_us = round(spec.delay_s * 1e6)
    jitter_us = round(spec.jitter_s * 1e6)
    if jitter_us > 0 and spec.jitter_distribution != "uniform" and delay_us == 0:
        raise KernelSpecError(
            f"jitter_distribution={spec.jitter_distribution!r} with delay_s={spec.delay_s!r}: "
            "tc accepts a distribution only with delay_s > 0 and jitter_s > 0 "
            "(use 'uniform' or a delay of at least 1 us)"
        )
    if spec.reorder > 0.0 and delay_us == 0:
        raise KernelSpecError(
            f"reorder={spec.reorder!r} with delay_s={spec.delay_s!r}: tc refuses reordering "
            "without a delay (allowed: delay_s >= 1e-6 s)"
        )
    if delay_us > 0 or jitter_us > 0:
        args += ["delay", _us(spec.delay_s)]
        if jitter_us > 0:
            args.append(_us(spec.jitter_s))
            if spec.jitter_correlation > 0.0:
                args.append(_pct(spec.jitter_correlation))
            if spec.jitter_distribution != "uniform":
                args += ["distribution", spec.jitter_distribution]
    if spec.loss_model == "gilbert_elliott":
        args += ["loss", "gemodel", _pct(spec.ge_p), _pct(spec.ge_r)]
        args += [_pct(spec.ge_loss_bad), _pct(spec.ge_loss_good)]
    elif spec.loss > 0.0:
        args += ["loss", "random", _pct(spec.loss)]
    if spec.duplicate > 0.0:
        args += ["duplicate", _pct(spec.duplicate)]
    if spec.reorder > 0.0:
        args += ["reorder", _pct(spec.reorder)]
        if spec.reorder_gap >= 2:  # tc turns 0 into 1, and gap without reorder is an error
            args += ["gap", str(spec.reorder_gap)]
    if spec.rate_bps is not None:
        args += ["rate", f"{max(1, round(spec.rate_bps))}bit"]
    if spec.queue_limit is not None:
        args += ["limit", str(spec.queue_limit)]
    return args


def tc_netem_commands(
    dev: str, spec: LinkDirectionSpec, *, netns: str | None = None
) -> list[list[str]]:
    """The netem qdisc of :func:`tc_netem_args`, plus a FIFO child when order must be kept.

    With ``preserve_order`` and jitter, a ``pfifo`` child under handle ``1:`` stops netem's
    time-ordered queue from reordering (the remedy ``tc-netem(8)`` gives).
    """
    commands = [tc_netem_args(dev, spec, netns=netns)]
    if spec.preserve_order and spec.jitter_s > 0.0:
        limit = str(spec.queue_limit) if spec.queue_limit is not None else "1000"
        prefix = ["tc", *(("-n", netns) if netns is not None else ())]
        commands.append([*prefix, "qdisc", "replace", "dev", dev, "parent", "1:1", "pfifo"])
        commands[-1] += ["limit", limit]
    return commands


def _is_impaired(spec: LinkDirectionSpec) -> bool:
    return spec != LinkDirectionSpec(preserve_order=spec.preserve_order)


@dataclass(frozen=True)
class NetnsLayout:
    """Names and addresses of a namespace pair (addresses as ``ADDR/PREFIX`` inside ``subnet``)."""

    ns_a: str
    ns_b: str
    addr_a: str = "192.0.2.1/24"
    addr_b: str = "192.0.2.2/24"
    dev_a: str = DEV_A
    dev_b: str = DEV_B

    def __post_init__(self) -> None:
        for field in ("ns_a", "ns_b"):
            name = getattr(self, field)
            if (
                not isinstance(name, str)
                or not 1 <= len(name) <= _NS_NAME_MAX
                or not all(c.isalnum() or c in "-_." for c in name)
                or name.startswith(".")
            ):
                raise KernelSpecError(
                    f"{field}={name!r} must be 1-{_NS_NAME_MAX} characters of [A-Za-z0-9._-]"
                )
        if self.ns_a == self.ns_b:
            raise KernelSpecError(f"ns_b={self.ns_b!r} must differ from ns_a")
        for field in ("addr_a", "addr_b"):
            try:
                ipaddress.ip_interface(getattr(self, field))
            except ValueError:
                raise KernelSpecError(
                    f"{field}={getattr(self, field)!r} is not ADDRESS/PREFIX"
                ) from None
        a, b = ipaddress.ip_interface(self.addr_a), ipaddress.ip_interface(self.addr_b)
        if a.network != b.network or a.ip == b.ip:
            raise KernelSpecError(
                f"addr_a={self.addr_a!r}, addr_b={self.addr_b!r}: need two different "
                "addresses in one subnet"
            )

    @property
    def ip_a(self) -> str:
        """A's address without the prefix."""
        return str(ipaddress.ip_interface(self.addr_a).ip)

    @property
    def ip_b(self) -> str:
        """B's address without the prefix."""
        return str(ipaddress.ip_interface(self.addr_b).ip)


def netns_setup_commands(
    layout: NetnsLayout, a_to_b: LinkDirectionSpec, b_to_a: LinkDirectionSpec
) -> list[list[str]]:
    """Every command that builds ``layout`` with netem on each egress (pure).

    The veth is created inside A with its peer created directly in B, so no interface ever
    appears in the root namespace. The qdiscs go on before the links come up, so a host without
    netem fails before any packet is sent. A direction with no impairment gets no qdisc.
    """
    a, b = layout.ns_a, layout.ns_b
    peer = ["peer", "name", layout.dev_b, "netns", b]
    commands = [
        ["ip", "netns", "add", a],
        ["ip", "netns", "add", b],
        ["ip", "-n", a, "link", "add", layout.dev_a, "type", "veth", *peer],
    ]
    for ns, dev, addr in ((a, layout.dev_a, layout.addr_a), (b, layout.dev_b, layout.addr_b)):
        commands.append(["ip", "-n", ns, "link", "set", "dev", "lo", "up"])
        # No IPv6 link-local address: nothing is sent that the test did not ask for.
        commands.append(["ip", "-n", ns, "link", "set", "dev", dev, "addrgenmode", "none"])
        commands.append(["ip", "-n", ns, "addr", "add", addr, "dev", dev])
    for ns, dev, spec in ((a, layout.dev_a, a_to_b), (b, layout.dev_b, b_to_a)):
        if _is_impaired(spec):
            commands += tc_netem_commands(dev, spec, netns=ns)
    for ns, dev in ((a, layout.dev_a), (b, layout.dev_b)):
        commands.append(["ip", "-n", ns, "link", "set", "dev", dev, "up"])
    return commands


def netns_teardown_commands(layout: NetnsLayout) -> list[list[str]]:
    """Commands that delete both namespaces (and with them the veth pair); pure."""
    return [["ip", "netns", "delete", layout.ns_a], ["ip", "netns", "delete", layout.ns_b]]


def _describe_failure(args: Sequence[str], result: subprocess.CompletedProcess[str]) -> str:
    detail = first_line(result.stderr) or first_line(result.stdout)
    detail = detail or f"exit status {result.returncode}"
    if args[:1] == ["tc"] and "unknown" in detail.lower():
        detail += " (this kernel has no netem qdisc)"
    return f"{' '.join(args)}: {detail}"


class NetnsPair:
    """Two network namespaces joined by a veth pair with netem per direction.

    ``a_to_b`` shapes what A sends to B (egress of ``veth-a``), ``b_to_a`` the reverse. Use as a
    context manager; a failure while building deletes whatever was made and raises
    :class:`KernelNetemError`. Namespace names are unique per instance (``zt<pid><hex>-a/-b``).
    """

    def __init__(
        self,
        a_to_b: LinkDirectionSpec,
        b_to_a: LinkDirectionSpec,
        *,
        layout: NetnsLayout | None = None,
        runner: Runner = run_command,
    ) -> None:
        tag = f"zt{os.getpid()}{secrets.token_hex(3)}"
        self.layout = layout or NetnsLayout(ns_a=f"{tag}-a", ns_b=f"{tag}-b")
        self._specs = (a_to_b, b_to_a)
        # Built now so a spec tc would refuse fails before anything is created.
        self._setup = netns_setup_commands(self.layout, a_to_b, b_to_a)
        self._runner = runner
        self._made: list[str] = []

    def _run(self, args: Sequence[str]) -> None:
        try:
            result = self._runner(args)
        except (OSError, subprocess.SubprocessError) as exc:
            raise KernelNetemError(f"{' '.join(args)}: {exc}") from None
        if result.returncode != 0:
            raise KernelNetemError(_describe_failure(args, result))

    def __enter__(self) -> NetnsPair:
        try:
            for args in self._setup:
                self._run(args)
                if args[:3] == ["ip", "netns", "add"]:
                    self._made.append(args[3])
        except BaseException:
            self.close()
            raise
        return self

    def set_netem(self, a_to_b: LinkDirectionSpec, b_to_a: LinkDirectionSpec) -> None:
        """Replace both directions' netem at run time (``tc qdisc replace``)."""
        for ns, dev, spec in (
            (self.layout.ns_a, self.layout.dev_a, a_to_b),
            (self.layout.ns_b, self.layout.dev_b, b_to_a),
        ):
            for args in tc_netem_commands(dev, spec, netns=ns):
                self._run(args)
        self._specs = (a_to_b, b_to_a)

    def exec_args(self, side: str, argv: Sequence[str]) -> list[str]:
        """``ip netns exec NS argv...`` to run ``argv`` inside namespace ``side`` ("a" or "b")."""
        if side not in ("a", "b"):
            raise ValueError(f"side={side!r} must be 'a' or 'b'")
        ns = self.layout.ns_a if side == "a" else self.layout.ns_b
        return ["ip", "netns", "exec", ns, *argv]

    def close(self) -> None:
        """Delete the namespaces this instance made (idempotent; errors are ignored)."""
        while self._made:
            ns = self._made.pop()
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                self._runner(["ip", "netns", "delete", ns])

    def __exit__(self, *_exc: object) -> None:
        self.close()
