"""The PyBullet plumbing every simulated world shares: one DIRECT client, a fixed step, a clock.

A world (quadrotor, arm) subclasses :class:`BulletWorld`, builds its bodies in ``_setup`` and
counts its steps in ``_steps``; the base owns the client and its lifetime (``close`` is
idempotent, the world is a context manager, a failed setup disconnects before it re-raises).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from types import TracebackType
from typing import Self

from zenoh_teleop.common.sim.quiet import silenced_c_output

with silenced_c_output():  # PyBullet prints a build banner when imported
    import pybullet
    from pybullet_utils.bullet_client import BulletClient


class BulletWorld:
    """A PyBullet DIRECT client stepping at ``physics_hz`` (Hz)."""

    def __init__(self, physics_hz: float) -> None:
        self._dt = 1.0 / float(physics_hz)
        self._steps = 0
        self._closed = False
        with silenced_c_output():  # ... and argv[0]= on every connect
            self._client = BulletClient(connection_mode=pybullet.DIRECT)

    def _build(self, setup: Callable[[], None]) -> None:
        """Run ``setup``; on any failure disconnect first, then re-raise."""
        try:
            setup()
        except BaseException:
            self.close()
            raise

    @property
    def dt_s(self) -> float:
        """Physics time step (s)."""
        return self._dt

    @property
    def time_s(self) -> float:
        """Physics time since start (s)."""
        return self._steps * self._dt

    @property
    def client(self) -> BulletClient:
        """This world's PyBullet client (for a renderer)."""
        return self._client

    def _on_close(self) -> None:
        """Drop the world's cached state before the client goes (subclasses)."""

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._on_close()
        with contextlib.suppress(pybullet.error):  # the server may already be gone
            self._client.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
