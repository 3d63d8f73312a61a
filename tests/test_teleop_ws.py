"""The teleop WebSocket end to end: a real client on loopback uvicorn drives the simulated arm.

The controller runs its 10 Hz loop on the reach_target task; the client streams twists at
30 Hz like the device page does, and reads the server's state messages.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from _teleop_server import TOKEN, serve
from demos.store import DemoStore, StoreError
from studio.teleop.controller import TeleopController


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    store = tmp_path_factory.mktemp("teleop") / "{task}.zarr"
    controller = TeleopController("reach_target", store_path=store, durable=False).start()
    with serve(controller) as address:
        yield controller, address
    controller.close()


def _url(address: str, token: str | None = TOKEN) -> str:
    return f"ws://{address}/ws/teleop" + (f"?token={token}" if token is not None else "")


def drain(ws) -> list[dict]:
    """Every message that has arrived, without waiting."""
    out = []
    while True:
        try:
            out.append(json.loads(ws.recv(timeout=0)))
        except TimeoutError:
            return out


def latest_state(ws, wait: float = 0.3) -> dict:
    time.sleep(wait)
    states = [m for m in drain(ws) if m["type"] == "state"]
    while not states:  # none queued yet: wait for the next (they come at 20 Hz)
        m = json.loads(ws.recv(timeout=2))
        if m["type"] == "state":
            states.append(m)
    return states[-1]


def request(ws, message: dict) -> dict:
    """Send one message and return the first reply that is not a state message."""
    ws.send(json.dumps(message))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = json.loads(ws.recv(timeout=10))
        if m["type"] != "state":
            return m
    raise AssertionError(f"no reply to {message}")


def reset(ws, seed: int) -> dict:
    """Reset the scene; the reply is the new state."""
    ws.send(json.dumps({"type": "reset", "seed": seed}))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = json.loads(ws.recv(timeout=10))
        if m["type"] == "state" and m["seed"] == seed and not m["recording"]:
            return m
    raise AssertionError(f"no state with seed {seed} after the reset")


def stream(ws, linear, seconds: float, angular=(0, 0, 0), hz: float = 30.0) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        ws.send(json.dumps({"type": "twist", "linear": list(linear), "angular": list(angular)}))
        drain(ws)
        time.sleep(1.0 / hz)


def store_count(controller) -> int:
    try:
        with DemoStore.open(controller.store_path(), "r") as s:
            return len(s)
    except StoreError:
        return 0


def test_twist_moves_the_arm_and_the_watchdog_stops_it(rig):
    controller, address = rig
    with connect(_url(address), max_queue=None) as ws:
        reset(ws, 0)
        start = np.array(latest_state(ws)["ee_position"])
        seconds = 1.2
        stream(ws, (0, 1, 0), seconds)  # +y at full scale: 0.25 m/s
        at_stop = np.array(latest_state(ws, wait=0.0)["ee_position"])
        settled = np.array(latest_state(ws, wait=0.6)["ee_position"])
        later = np.array(latest_state(ws, wait=0.8)["ee_position"])
    moved = settled - start
    # The last twist holds until the watchdog trips (70 ms, slowing over its ramp): at most the
    # speed limit for the stream and the coast. Less on a loaded machine, where a send that lags
    # 70 ms trips the watchdog mid-stream (0.229 of 0.307 m in a full suite run).
    expected = controller.limits.max_linear * (seconds + controller.limits.coast_s() / 2)
    assert 0.5 * expected < moved[1] < 1.2 * expected, f"moved {moved}, expected at most {expected:.3f} m along +y"
    assert abs(moved[0]) < 0.03 and abs(moved[2]) < 0.03, f"moved off-axis: {moved}"
    # The stream stopped: within the watchdog (70 ms) and the arm's lag it halts, then stays.
    assert np.linalg.norm(settled - at_stop) < 0.10
    assert np.linalg.norm(later - settled) < 0.005, f"still moving after the stream stopped: {later - settled}"


def test_state_messages_arrive_at_least_10_hz(rig):
    _, address = rig
    with connect(_url(address), max_queue=None) as ws:
        drain(ws)
        time.sleep(2.0)
        states = [m for m in drain(ws) if m["type"] == "state"]
    assert len(states) >= 20, f"{len(states)} state messages in two seconds"
    s = states[-1]
    assert {"ee_position", "gripper", "recording", "episodes", "task"} <= set(s)
    assert s["task"] == "reach_target" and s["target_episodes"] == 40


def test_saved_episode_lands_in_the_store_as_teleop(rig):
    controller, address = rig
    before = store_count(controller)
    with connect(_url(address), max_queue=None) as ws:
        reset(ws, 3)
        assert request(ws, {"type": "record", "action": "start"})["status"] == "started"
        stream(ws, (1, 0, 0), 0.8)
        stream(ws, (0, 0, 0), 0.3)
        steps = latest_state(ws, wait=0.0)["steps"]
        reply = request(ws, {"type": "record", "action": "save"})
        after_state = latest_state(ws)
    assert reply["status"] == "saved", reply
    assert reply["length"] >= steps >= 8  # 1.1 s at 10 Hz, give or take the save itself
    with DemoStore.open(controller.store_path(), "r") as store:
        assert len(store) == before + 1
        ep = store.episode(reply["episode"])
    rec = ep.meta
    assert rec["source"] == "teleop" and rec["task"] == "reach_target" and rec["seed"] == 3
    assert rec["length"] == reply["length"] == len(ep.data["action"]) == len(ep.data["state"])
    assert rec["instruction"] and rec["targets"] == ["sphere"]
    assert rec["success"] is reply["success"]
    # The recorded action is the commanded target: it moved forward (+x) at <= 0.25 m/s.
    x = ep.data["action"][:, 0]
    assert x[-1] - x[0] > 0.1
    assert np.max(np.diff(x)) <= 0.25 / 10 + 1e-6
    assert after_state["episodes"] == before + 1 and not after_state["recording"]
    assert after_state["seed"] == 4  # a save moves on to the next scene


def test_discard_leaves_the_store_unchanged(rig):
    controller, address = rig
    before = store_count(controller)
    with connect(_url(address), max_queue=None) as ws:
        request(ws, {"type": "record", "action": "start"})
        stream(ws, (0, -1, 0), 0.5)
        reply = request(ws, {"type": "record", "action": "discard"})
        state = latest_state(ws)
    assert reply["status"] == "discarded" and reply["length"] >= 3
    assert store_count(controller) == before
    assert not state["recording"] and state["episodes"] == before


@pytest.mark.parametrize("token", [None, "", "wrong-token"])
def test_socket_without_the_token_is_refused(rig, token):
    _, address = rig
    with pytest.raises(InvalidStatus) as err:
        connect(_url(address, token))
    assert err.value.response.status_code == 403


def test_malformed_messages_get_an_error_and_change_nothing(rig):
    controller, address = rig
    bad = [
        "not json",
        "[1, 2]",
        json.dumps({"type": "teleport"}),
        json.dumps({"type": "twist", "linear": [2, 0, 0]}),
        json.dumps({"type": "twist", "linear": [0, 0]}),
        '{"type": "twist", "linear": [NaN, 0, 0]}',
        json.dumps({"type": "twist", "linear": [1, 0, 0], "extra": 1}),
        json.dumps({"type": "gripper", "command": "squeeze"}),
        json.dumps({"type": "record", "action": "save"}),  # not recording
        json.dumps({"type": "reset", "task": "juggle"}),
    ]
    with connect(_url(address), max_queue=None) as ws:
        reset(ws, 0)
        before = latest_state(ws, wait=0.5)
        errors = []
        for raw in bad:
            ws.send(raw)
            deadline = time.monotonic() + 5
            while True:
                m = json.loads(ws.recv(timeout=5))
                if m["type"] != "state":
                    break
                assert time.monotonic() < deadline
            assert m["type"] == "error" and m["error"], raw
            errors.append(m["error"])
        after = latest_state(ws, wait=0.5)
    assert "juggle" in errors[-1] and "reach_target" in errors[-1]  # the error names what exists
    assert "teleport" in errors[2]
    for key in ("ee_target", "gripper_closed", "recording", "episodes", "task", "seed"):
        assert after[key] == before[key], key
    assert math.dist(after["ee_position"], before["ee_position"]) < 0.005


def test_gripper_toggle_over_the_socket(rig):
    _, address = rig
    with connect(_url(address), max_queue=None) as ws:
        reset(ws, 0)
        open_state = latest_state(ws)
        ws.send(json.dumps({"type": "gripper", "command": "toggle"}))
        closed_state = latest_state(ws, wait=1.0)
        ws.send(json.dumps({"type": "gripper", "command": "open"}))
        reopened = latest_state(ws, wait=1.0)
    assert not open_state["gripper_closed"] and closed_state["gripper_closed"] and not reopened["gripper_closed"]
    assert closed_state["gripper"] < open_state["gripper"] - 0.02  # the fingers really closed
