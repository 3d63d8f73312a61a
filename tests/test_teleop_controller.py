"""TeleopController ticked by hand with a fake clock: speed limits, deadzone, watchdog, the
one-driver lease, workspace clipping, task changes; and the server-side SpaceMouse device
mapping with a stand-in for the ``pyspacemouse`` module (no hardware here).
"""

from __future__ import annotations

import sys
import time
import types

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from studio.teleop.controller import TeleopController, TeleopLimits
from studio.teleop.devices import DeviceUnavailable, SpaceMouse, start_spacemouse
from tests._wait import poll


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    clock = Clock()
    store = tmp_path_factory.mktemp("teleop-unit") / "{task}.zarr"
    controller = TeleopController("reach_target", store_path=store, durable=False, clock=clock)
    yield controller, clock
    controller.close()


def drive(controller, clock, linear=(0, 0, 0), angular=(0, 0, 0), ticks=10, source="a"):
    """Stream a twist at 40 Hz (the device page sends at 50) for ``ticks`` control ticks."""
    for _ in range(ticks):
        for _ in range(4):
            controller.twist(linear, angular, source=source)
            clock.t += 0.025
        controller.tick()


def test_linear_and_angular_speed_limits(rig):
    controller, clock = rig
    controller.reset(0)
    s0 = controller.state_message()
    drive(controller, clock, linear=(0, 0, -1), angular=(0, 0, 1), ticks=10)
    s1 = controller.state_message()
    assert s0["ee_target"][2] - s1["ee_target"][2] == pytest.approx(0.25, abs=1e-6)  # 1 s at 0.25 m/s
    turn = Rotation.from_quat(s1["ee_quaternion"]) * Rotation.from_quat(s0["ee_quaternion"]).inv()
    assert turn.as_rotvec() == pytest.approx([0, 0, 0.6], abs=1e-6)  # 1 s at 0.6 rad/s about z
    clock.t += 1.0
    for _ in range(5):
        controller.tick()  # let the arm catch up (the last twist still drives its watchdog first)
    s2 = controller.state_message()
    assert s2["ee_target"][2] == pytest.approx(s2["ee_position"][2], abs=0.01)


def test_deadzone_and_rescaling(rig):
    controller, clock = rig
    controller.reset(0)
    z0 = controller.state_message()["ee_target"][2]
    drive(controller, clock, linear=(0, 0, 0.04), ticks=3)
    assert controller.state_message()["ee_target"][2] == z0  # inside the 0.05 deadzone
    drive(controller, clock, linear=(0, 0, 0.5), ticks=4)
    expected = 4 * 0.1 * 0.25 * (0.5 - 0.05) / 0.95
    assert controller.state_message()["ee_target"][2] - z0 == pytest.approx(expected, abs=1e-6)


def test_watchdog_stops_the_target_when_twists_stop(rig):
    controller, clock = rig
    lim = controller.limits
    w, v = lim.watchdog_s, lim.max_linear
    assert lim.coast_s() * v <= 0.015, "the target coasts at most 1.5 cm at the speed limit"
    controller.reset(0)
    controller.tick()
    controller.twist((1, 0, 0), (0, 0, 0), source="a")
    x0 = controller.state_message()["ee_target"][0]
    clock.t += w / 2  # before the ramp: full speed
    controller.tick()
    x1 = controller.state_message()["ee_target"][0]
    assert x1 - x0 == pytest.approx(v * w / 2, abs=1e-6)
    clock.t += w  # 1.5 watchdogs since the twist: this tick drives only to the deadline
    controller.tick()
    x2 = controller.state_message()["ee_target"][0]
    # to the deadline, not to now, and slowing over the ramp: half of it at full speed
    assert x2 - x1 == pytest.approx(v * (w - lim.ramp_s / 2 - w / 2), abs=1e-6)
    assert x2 - x0 == pytest.approx(v * lim.coast_s(), abs=1e-6)
    clock.t += 0.1
    controller.tick()
    assert controller.state_message()["ee_target"][0] == x2
    assert not controller.state_message()["moving"]


def test_a_twist_slows_over_the_watchdogs_ramp(rig):
    """Inside the ramp the speed falls linearly: a tick ending halfway down moves 3/8 of a ramp."""
    controller, clock = rig
    lim = controller.limits
    controller.reset(0)
    controller.tick()
    controller.twist((1, 0, 0), (0, 0, 0), source="a")
    x0 = controller.state_message()["ee_target"][0]
    clock.t += lim.watchdog_s - lim.ramp_s  # to the ramp's start
    controller.tick()
    x1 = controller.state_message()["ee_target"][0]
    clock.t += lim.ramp_s / 2  # halfway down the ramp: speed 1 -> 0.5, mean 0.75
    controller.tick()
    x2 = controller.state_message()["ee_target"][0]
    assert x1 - x0 == pytest.approx(lim.max_linear * (lim.watchdog_s - lim.ramp_s), abs=1e-6)
    assert x2 - x1 == pytest.approx(lim.max_linear * 0.75 * lim.ramp_s / 2, abs=1e-6)
    assert controller.state_message()["moving"]


def test_a_single_message_just_before_a_tick_coasts_no_further_than_the_watchdog(rig):
    """A stream's first twist drives from its arrival, not from the last tick: one message that
    lands 1 ms before a tick, after an idle spell, moves the target its coast and no more."""
    controller, clock = rig
    lim = controller.limits
    controller.reset(0)
    controller.tick()
    x0 = controller.state_message()["ee_target"][0]
    clock.t += 0.099
    controller.twist((1, 0, 0), (0, 0, 0), source="a")
    clock.t += 0.001
    controller.tick()
    x1 = controller.state_message()["ee_target"][0]
    assert x1 - x0 == pytest.approx(lim.max_linear * 0.001, abs=1e-6)
    for _ in range(3):
        clock.t += 0.1
        controller.tick()
    moved = controller.state_message()["ee_target"][0] - x0
    assert moved == pytest.approx(lim.max_linear * lim.coast_s(), abs=1e-6)


def test_limits_refuse_a_ramp_longer_than_the_watchdog():
    with pytest.raises(ValueError, match="ramp_s"):
        TeleopLimits(watchdog_s=0.1, ramp_s=0.2)


def test_a_diagonal_twist_is_no_faster_than_the_speed_limit(rig):
    controller, clock = rig
    controller.reset(0)
    s0 = controller.state_message()
    drive(controller, clock, linear=(1, 1, 1), angular=(1, 1, 1), ticks=4)
    s1 = controller.state_message()
    moved = np.linalg.norm(np.subtract(s1["ee_target"], s0["ee_target"]))
    assert moved == pytest.approx(4 * 0.1 * 0.25, abs=1e-6)  # 0.25 m/s along the diagonal, not 0.43
    turn = Rotation.from_quat(s1["ee_quaternion"]) * Rotation.from_quat(s0["ee_quaternion"]).inv()
    assert turn.magnitude() == pytest.approx(4 * 0.1 * 0.6, abs=1e-6)


@pytest.mark.parametrize("message, says", [
    ('{"type": "twist", "linear": ["1", 0, 0]}', "linear"),
    ('{"type": "twist", "linear": [true, 0, 0]}', "linear"),
    ('{"type": "reset", "seed": ' + "9" * 4400 + "}", "ordinary numbers"),
    ('{"type": "reset", "seed": 99999999999}', "seed"),
    ("[" * 3000 + "]" * 3000, "nests too deeply"),
])
def test_bad_frames_get_an_error_and_move_nothing(rig, message, says):
    controller, clock = rig
    controller.reset(0)
    before = controller.state_message()
    reply = controller.handle_message(message, source="a")
    assert reply["type"] == "error" and says in reply["error"], reply
    clock.t += 0.1
    controller.tick()
    assert controller.state_message()["ee_target"] == before["ee_target"]
    assert controller.state_message()["seed"] == before["seed"]


def test_one_driver_at_a_time(rig):
    controller, clock = rig
    controller.reset(0)
    drive(controller, clock, linear=(0, 1, 0), ticks=1, source="ws:1")
    err = controller.handle_message({"type": "twist", "linear": [0, -1, 0]}, source="ws:2")
    assert err["type"] == "error" and "ws:1 is driving" in err["error"]
    # An idle stream of zeros from the other page is ignored, not an error, and does not stop ws:1.
    assert controller.handle_message({"type": "twist"}, source="ws:2") is None
    y = controller.state_message()["ee_target"][1]
    controller.twist((0, 1, 0), (0, 0, 0), source="ws:1")
    clock.t += 0.1
    controller.tick()
    assert controller.state_message()["ee_target"][1] > y
    clock.t += 1.5  # ws:1 idle past the 1 s lease: ws:2 may take over
    assert controller.handle_message({"type": "twist", "linear": [0, -1, 0]}, source="ws:2") is None


def test_target_stays_in_the_workspace(rig):
    controller, clock = rig
    controller.reset(0)
    drive(controller, clock, linear=(1, 0, 0), ticks=40)
    s = controller.state_message()
    assert s["ee_target"][0] <= 0.85 + 1e-9  # sim.robot.WORKSPACE_HIGH
    assert s["ee_target"][0] - s["ee_position"][0] <= controller.limits.leash + 1e-6


def test_recording_rules_and_task_change(rig):
    controller, clock = rig
    controller.reset(0)
    assert controller.handle_message({"type": "record", "action": "start"})["status"] == "started"
    assert "already recording" in controller.handle_message({"type": "record", "action": "start"})["error"]
    assert "no steps yet" in controller.handle_message({"type": "record", "action": "save"})["error"]
    assert "save or discard" in controller.handle_message({"type": "reset"})["error"]
    drive(controller, clock, linear=(0, 0, 1), ticks=2)
    assert controller.handle_message({"type": "record", "action": "discard"})["length"] == 2
    state = controller.handle_message({"type": "reset", "task": "pick_and_lift", "seed": 5})
    assert state["type"] == "state" and state["task"] == "pick_and_lift" and state["seed"] == 5
    assert controller.store_path().name == "pick_and_lift.zarr"
    controller.reset(0, "reach_target")


def test_limits_are_validated():
    with pytest.raises(ValueError, match="speed limits must be positive"):
        TeleopLimits(max_linear=0)
    with pytest.raises(ValueError, match="deadzone"):
        TeleopLimits(deadzone=1.0)


# Server-side SpaceMouse ---------------------------------------------------------------


def fake_pyspacemouse(states: list) -> types.ModuleType:
    """A stand-in exposing pyspacemouse's API: open() -> device, read() -> state, close()."""
    mod = types.ModuleType("pyspacemouse")
    it = iter(states)
    mod.last = states[0]

    def read():
        mod.last = next(it, mod.last)
        return mod.last

    mod.open = lambda **kw: object()
    mod.read = read
    mod.close = lambda: None
    return mod


def sm_state(x=0.0, y=0.0, z=0.0, roll=0.0, pitch=0.0, yaw=0.0, buttons=(0, 0)):
    return types.SimpleNamespace(t=0.0, x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, buttons=list(buttons))


def test_spacemouse_axes_map_to_the_world_frame(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake_pyspacemouse([
        sm_state(x=0.5, y=1.0, z=-0.2, yaw=0.3),
        sm_state(x=0.5, y=1.0, roll=0.4, pitch=-0.1, yaw=0.3, buttons=(1, 0)),
    ]))
    with SpaceMouse() as mouse:
        r = mouse.read()
        assert r.linear == (1.0, -0.5, -0.2) and r.angular == (0.0, 0.0, 0.0)  # away -> +x, right -> -y
        r = mouse.read()
        assert r.linear == (0.0, 0.0, 0.0) and r.angular == pytest.approx((0.4, -0.1, -0.3))  # button 0: rotation only


def test_spacemouse_pump_drives_the_controller_and_toggles_on_press(rig, monkeypatch):
    controller, clock = rig
    controller.reset(0)
    clock.t += 2.0
    pressed = [sm_state(y=1.0, buttons=(0, 1))] * 3 + [sm_state(y=1.0, buttons=(0, 0))]
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake_pyspacemouse(pressed))
    pump = start_spacemouse(controller, hz=100)
    assert pump is not None
    try:
        time.sleep(0.2)
    finally:
        pump.stop()
    assert pump.error is None
    x0 = controller.state_message()["ee_target"][0]
    clock.t += 0.05  # the tick comes after the twists (a stream drives from its first message on)
    controller.tick()
    assert controller.state_message()["gripper_closed"]  # one press -> one toggle
    assert controller.state_message()["ee_target"][0] > x0  # its twist reached the controller


def test_spacemouse_without_the_package_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # import fails
    with pytest.raises(DeviceUnavailable, match="pip install pyspacemouse"):
        SpaceMouse().connect()
    assert start_spacemouse(object()) is None  # type: ignore[arg-type]


def test_an_idle_loop_stops_stepping_until_input_or_a_viewer_wants_it(tmp_path):
    clock = Clock()
    controller = TeleopController("reach_target", store_path=tmp_path / "{task}.zarr", durable=False, clock=clock)
    try:
        assert not controller.idle()  # just reset: awake for a while
        clock.t += 10.0
        assert controller.idle()  # nobody drives, records or watches: the loop would only burn a core
        controller.gripper("toggle", source="keyboard")
        assert not controller.idle()
        clock.t += 10.0
        controller.wanted = lambda: True  # the studio is in Collect mode
        assert not controller.idle()
        controller.wanted = None
        controller.record("start")
        assert not controller.idle()
        controller.record("discard")
        clock.t += 10.0
        assert controller.idle()
        controller.start()
        before = controller.env.step_count
        time.sleep(0.5)
        assert controller.env.step_count == before, "an idle loop kept stepping the simulation"
        controller.twist((0.5, 0, 0), (0, 0, 0), source="a")
        assert poll(lambda: controller.env.step_count > before), "input did not wake the loop"
    finally:
        controller.close()


