"""Hardware operator backends (optional extra ``devices``): gamepad (pygame) and SpaceMouse
(pyspacemouse). Same interface as ``operator_devices`` (open, read -> :class:`Reading`, render,
close); the library is imported on ``open`` only, so the rest of the project never needs it.

Both give the wrench in the master body frame (its camera frame: x right, y down = image
down, z towards the target below; so *up* is ``-z``), in N and N m, scaled by ``max_n`` and
``max_nm`` from the device's normalised axes in [-1, 1]:

**gamepad** (pygame joystick 0): left stick x -> ``f_x``, left stick y (down positive in
pygame) -> ``f_y``, right stick y (push forward = up) -> ``f_z``, right stick x -> ``τ_z``;
a dead zone (default 0.1) rescaled so the output is continuous; nothing is applied unless the
deadman button (default 4, the left shoulder) is held; the quit button (default 6, back)
quits.

**spacemouse** (pyspacemouse; its axes: x right, y forward, z up, yaw about z): ``f_x = x``,
``f_y = -y`` (forward = image up), ``f_z = -z`` (lift = up), ``τ_z = -yaw``, dead zone 0.05; the
right button quits.

A missing library or device is one :class:`DeviceError` line naming the extra, the device and
the permission to check.
"""

from __future__ import annotations

import importlib
from typing import Any

from zenoh_teleop.common.bilateral.operator_wire import OperatorFeedback
from zenoh_teleop.master.operator_devices import DeviceError, Reading

EXTRA_HINT = "pip install 'zenoh-teleop[devices]'"


def _import(module: str, backend: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DeviceError(
            f"operator backend {backend} needs the {module} package: {EXTRA_HINT} ({exc})"
        ) from exc


def dead_zone(a: float, dz: float) -> float:
    """``a`` in [-1, 1] with ``|a| <= dz`` as 0, rescaled so the output is continuous."""
    a = max(-1.0, min(1.0, float(a)))
    if abs(a) <= dz:
        return 0.0
    return (abs(a) - dz) / (1.0 - dz) * (1.0 if a > 0 else -1.0)


class GamepadBackend:
    """A pygame joystick as the operator's hand (``pygame`` injectable for tests)."""

    name = "gamepad"

    def __init__(
        self,
        max_n: float = 20.0,
        max_nm: float = 2.0,
        dead: float = 0.1,
        deadman_button: int = 4,
        quit_button: int = 6,
        index: int = 0,
        pygame: Any = None,
    ) -> None:
        self.max_n, self.max_nm, self.dead = max_n, max_nm, dead
        self.deadman_button, self.quit_button, self.index = deadman_button, quit_button, index
        self._pygame = pygame
        self._js: Any = None

    def open(self) -> None:
        pg = self._pygame if self._pygame is not None else _import("pygame", "gamepad")
        self._pygame = pg
        pg.init()
        pg.joystick.init()
        count = pg.joystick.get_count()
        if count <= self.index:
            raise DeviceError(
                f"operator backend gamepad: no joystick {self.index} (pygame sees {count}); "
                "plug one in and check read permission on /dev/input/js* and event*"
            )
        self._js = pg.joystick.Joystick(self.index)
        self._js.init()
        needed = max(self.deadman_button, self.quit_button) + 1
        if self._js.get_numaxes() < 4 or self._js.get_numbuttons() < needed:
            raise DeviceError(
                f"operator backend gamepad: {self._js.get_name()} has "
                f"{self._js.get_numaxes()} axes and {self._js.get_numbuttons()} buttons; "
                f"needs 4 axes and {needed} buttons"
            )

    def read(self, t_s: float) -> Reading:
        self._pygame.event.pump()
        js = self._js
        if js.get_button(self.quit_button):
            return Reading(quit=True)
        if not js.get_button(self.deadman_button):
            return Reading()
        ax = [dead_zone(js.get_axis(k), self.dead) for k in range(4)]
        f = (self.max_n * ax[0], self.max_n * ax[1], self.max_n * ax[3])
        return Reading(f, (0.0, 0.0, self.max_nm * ax[2]))

    def render(self, sent: Reading, feedback: OperatorFeedback | None) -> None:
        return None  # a gamepad has no force display (rumble is not a force)

    def close(self) -> None:
        if self._js is not None:
            self._js.quit()
            self._js = None
        if self._pygame is not None:
            self._pygame.quit()


class SpaceMouseBackend:
    """A 3Dconnexion SpaceMouse through pyspacemouse (module injectable for tests).

    Axes as in the module docstring; the right button quits."""

    name = "spacemouse"

    def __init__(
        self, max_n: float = 20.0, max_nm: float = 2.0, dead: float = 0.05, lib: Any = None
    ) -> None:
        self.max_n, self.max_nm, self.dead = max_n, max_nm, dead
        self._lib = lib
        self._opened = False

    def open(self) -> None:
        lib = self._lib if self._lib is not None else _import("pyspacemouse", "spacemouse")
        self._lib = lib
        try:
            ok = lib.open()
        except Exception as exc:  # hidapi errors: no device, no permission
            ok, why = False, f"{type(exc).__name__}: {exc}"
        else:
            why = "pyspacemouse.open() found no device"
        if not ok:
            raise DeviceError(
                f"operator backend spacemouse: {why}; plug it in and check read permission "
                "on /dev/hidraw* (a udev rule for 3Dconnexion, vendor 256f or 046d)"
            )
        self._opened = True

    def read(self, t_s: float) -> Reading:
        state = self._lib.read()
        if state is None:
            return Reading()
        buttons = list(getattr(state, "buttons", []) or [])
        if len(buttons) > 1 and buttons[1]:
            return Reading(quit=True)
        d = self.dead
        x, y, z = (dead_zone(getattr(state, k), d) for k in ("x", "y", "z"))
        yaw = dead_zone(state.yaw, d)
        return Reading(
            (self.max_n * x, -self.max_n * y, -self.max_n * z), (0.0, 0.0, -self.max_nm * yaw)
        )

    def render(self, sent: Reading, feedback: OperatorFeedback | None) -> None:
        return None

    def close(self) -> None:
        if self._opened:
            close = getattr(self._lib, "close", None)
            if close is not None:
                close()
            self._opened = False
