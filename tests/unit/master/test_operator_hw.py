"""Gamepad and SpaceMouse backends at their library boundary, with fake device modules."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from zenoh_teleop.master.operator_devices import DeviceError, Reading
from zenoh_teleop.master.operator_hw import GamepadBackend, SpaceMouseBackend, dead_zone


class FakeJoystick:
    def __init__(self, axes: list[float], buttons: list[int]) -> None:
        self.axes, self.buttons = axes, buttons
        self.closed = False

    def init(self) -> None: ...

    def quit(self) -> None:
        self.closed = True

    def get_name(self) -> str:
        return "fake pad"

    def get_numaxes(self) -> int:
        return len(self.axes)

    def get_numbuttons(self) -> int:
        return len(self.buttons)

    def get_axis(self, k: int) -> float:
        return self.axes[k]

    def get_button(self, k: int) -> int:
        return self.buttons[k]


def fake_pygame(joysticks: list[FakeJoystick]) -> Any:
    pumped: list[int] = []
    return SimpleNamespace(
        init=lambda: None,
        quit=lambda: None,
        event=SimpleNamespace(pump=lambda: pumped.append(1)),
        joystick=SimpleNamespace(
            init=lambda: None,
            get_count=lambda: len(joysticks),
            Joystick=lambda i: joysticks[i],
        ),
        pumped=pumped,
    )


def test_dead_zone_is_continuous_and_bounded() -> None:
    assert dead_zone(0.05, 0.1) == 0.0
    assert dead_zone(0.1, 0.1) == 0.0
    assert dead_zone(0.55, 0.1) == pytest.approx(0.5)
    assert dead_zone(-1.0, 0.1) == -1.0
    assert dead_zone(3.0, 0.1) == 1.0


def test_gamepad_maps_sticks_to_the_body_wrench_only_with_the_deadman_held() -> None:
    js = FakeJoystick([0.55, -1.0, 0.1, -0.55], [0] * 8)
    pad = GamepadBackend(max_n=10.0, max_nm=2.0, pygame=fake_pygame([js]))
    pad.open()
    assert pad.read(0.0) == Reading()  # deadman released: nothing
    js.buttons[4] = 1
    r = pad.read(0.1)
    assert r.f == pytest.approx((5.0, -10.0, -5.0)) and r.tau == (0.0, 0.0, 0.0)
    js.buttons[6] = 1
    assert pad.read(0.2).quit
    pad.close()
    assert js.closed


def test_gamepad_errors_are_one_clear_line() -> None:
    with pytest.raises(DeviceError, match=r"no joystick 0 \(pygame sees 0\)"):
        GamepadBackend(pygame=fake_pygame([])).open()
    with pytest.raises(DeviceError, match="has 2 axes and 8 buttons; needs 4 axes"):
        GamepadBackend(pygame=fake_pygame([FakeJoystick([0, 0], [0] * 8)])).open()


def test_missing_extra_names_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_devices(name: str, *args: Any, **kw: Any) -> Any:
        if name in ("pygame", "pyspacemouse"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_devices)
    for backend in (GamepadBackend(), SpaceMouseBackend()):
        with pytest.raises(DeviceError, match=r"pip install 'zenoh-teleop\[devices\]'"):
            backend.open()


def test_spacemouse_axes_and_quit() -> None:
    state = SimpleNamespace(x=0.5, y=0.5, z=1.0, roll=0.0, pitch=0.0, yaw=-1.0, buttons=[0, 0])
    lib = SimpleNamespace(open=lambda: True, read=lambda: state, close=lambda: None)
    sm = SpaceMouseBackend(max_n=10.0, max_nm=1.0, dead=0.0, lib=lib)
    sm.open()
    r = sm.read(0.0)
    assert r.f == pytest.approx((5.0, -5.0, -10.0)) and r.tau == pytest.approx((0.0, 0.0, 1.0))
    state.buttons = [0, 1]
    assert sm.read(0.1).quit
    sm.close()


def test_spacemouse_without_a_device() -> None:
    lib = SimpleNamespace(open=lambda: None, read=lambda: None)
    with pytest.raises(DeviceError, match="found no device; plug it in and check read permission"):
        SpaceMouseBackend(lib=lib).open()

    def denied() -> bool:
        raise OSError("open failed")

    with pytest.raises(DeviceError, match="OSError: open failed"):
        SpaceMouseBackend(lib=SimpleNamespace(open=denied)).open()
