"""The camera's viewer stream: a Zenoh publisher on ``teleop/<sid>/<role>/image``.

:class:`ZenohImageStream` is a small picklable description that a camera worker process
(:mod:`common.sim.camera_worker`) opens on its side with :meth:`ZenohImageStream.open`: the
worker gets its own Zenoh session, joined to its node's endpoints, so neither the encoding
nor the put ever runs in the node's control tick. Payloads are
:mod:`common.vision.image_message` bytes. Best effort: ``congestion_control=DROP``, low
priority; a viewer that lags loses frames, never the control streams.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from zenoh_teleop.common.transport.net import NetConfig, _check_chunk, open_session

__all__ = ["ZenohImageSink", "ZenohImageStream", "image_key", "worker_net"]


def image_key(sid: str, role: str) -> str:
    """Key of a node's camera stream: ``teleop/<sid>/<role>/image``."""
    _check_chunk("sid", sid)
    _check_chunk("role", role)
    return f"teleop/{sid}/{role}/image"


def worker_net(node_net: NetConfig) -> NetConfig:
    """How a helper process of a node joins the same network: it connects to every endpoint
    the node listens on or connects to. A peer listens on a free port of the node's listen
    address: peers do not forward each other's puts, so a viewer (told of the helper by
    Zenoh's gossip) must be able to connect to it."""
    listen: tuple[str, ...] = ()
    if node_net.mode == "peer" and node_net.listen:
        proto, _, address = node_net.listen[0].partition("/")
        host = address.rsplit(":", 1)[0]
        listen = (f"{proto}/{host}:0",)
    return NetConfig(
        mode=node_net.mode,
        listen=listen,
        connect=tuple(dict.fromkeys((*node_net.listen, *node_net.connect))),
        multicast_scouting=node_net.multicast_scouting,
        config_file=node_net.config_file,
        lease_s=node_net.lease_s,
    )


class ZenohImageSink:
    """An open stream: :meth:`put` publishes one payload; :meth:`close` ends the session."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._session = session
        self._publisher = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_LOW,
        )

    def put(self, payload: bytes) -> None:
        self._publisher.put(payload)

    def close(self) -> None:
        try:
            self._publisher.undeclare()
        finally:
            self._session.close()


@dataclass(frozen=True)
class ZenohImageStream:
    """Where and how often ``role``'s camera streams (``stream_hz`` > 0, Hz of the node's
    clock): a session on ``net``, a publisher on :func:`image_key`."""

    net: NetConfig
    sid: str
    role: str
    stream_hz: float
    record_path: str | None = None  # also append the payloads to this file (the run folder)

    def open(self) -> ZenohImageSink:
        return ZenohImageSink(open_session(self.net), image_key(self.sid, self.role))
