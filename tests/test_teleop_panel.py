"""The viser teleop panel and gizmo, driven through viser's real client in Chromium.

A viser server gives each connecting client its own panel (as the studio does for
token holders); Playwright holds a jog button and clicks the gripper button; the arm moves
server-side. The gizmo's drag callback is fired with viser's own event type.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from _teleop_server import _free_port, wait_for
from studio.cli.studio import CHROMIUM as CHROMIUM_PATH, CHROMIUM_ARGS
from studio.teleop.controller import TeleopController
from studio.teleop.panel import add_ee_gizmo, add_teleop_panel, status_markdown

CHROMIUM = Path(CHROMIUM_PATH)
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed"),
]



@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    viser = pytest.importorskip("viser")
    playwright = pytest.importorskip("playwright.sync_api")
    store = tmp_path_factory.mktemp("teleop-panel") / "{task}.zarr"
    controller = TeleopController("reach_target", store_path=store, durable=False).start()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    rig = {"allowed": True, "clients": [], "gizmos": []}
    ready = threading.Event()

    @server.on_client_connect
    def _(client) -> None:
        add_teleop_panel(client.gui, controller, allowed=lambda c: rig["allowed"])
        rig["gizmos"].append(add_ee_gizmo(client.scene, controller, allowed=lambda c: rig["allowed"]))
        rig["clients"].append(client)
        ready.set()

    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        assert ready.wait(30), "viser's client did not connect"
        page.get_by_role("button", name="+y left").wait_for(timeout=30_000)
        yield page, controller, rig
        browser.close()
    server.stop()
    controller.close()


def hold(page, label: str, seconds: float) -> None:
    button = page.get_by_role("button", name=label)
    button.scroll_into_view_if_needed()
    button.hover()
    page.mouse.down()
    time.sleep(seconds)
    page.mouse.up()


def test_holding_a_jog_button_moves_the_arm(studio):
    page, controller, rig = studio
    rig["allowed"] = True
    start = np.array(controller.state_message()["ee_position"])
    hold(page, "+y left", 1.0)
    time.sleep(0.3)  # past the 70 ms watchdog and the arm's settling
    released = np.array(controller.state_message()["ee_position"])
    time.sleep(0.5)
    moved = np.array(controller.state_message()["ee_position"]) - start
    # Jog speed 0.5 of 0.25 m/s for about a second (plus the hold's first repeat): 0.125 m on a
    # quiet machine. The page repeats the held button's twist, and the watchdog stops the arm
    # when the repeats lag 70 ms, so a loaded machine moves it less (0.061 m in a full suite run).
    assert 0.03 < moved[1] < 0.2, f"holding +y moved the arm {moved}"
    assert abs(moved[0]) < 0.03 and abs(moved[2]) < 0.03
    assert np.linalg.norm(moved + start - released) < 0.015, "the arm went on moving after the button was released"


def test_a_client_that_is_not_allowed_moves_nothing(studio):
    page, controller, rig = studio
    rig["allowed"] = False
    try:
        start = np.array(controller.state_message()["ee_position"])
        hold(page, "-y right", 0.8)
        page.get_by_role("button", name="Gripper open / close").click()
        time.sleep(0.6)
        state = controller.state_message()
        assert np.linalg.norm(np.array(state["ee_position"]) - start) < 0.005
        assert not state["gripper_closed"]
    finally:
        rig["allowed"] = True


def test_gripper_and_record_buttons(studio):
    page, controller, _ = studio
    page.get_by_role("button", name="Gripper open / close").click()
    wait_for(lambda: controller.state_message()["gripper_closed"], what="the gripper to close")
    page.get_by_role("button", name="Record").click()
    wait_for(lambda: controller.state_message()["recording"], what="recording")
    time.sleep(0.5)
    page.get_by_role("button", name="Discard episode").click()
    wait_for(lambda: not controller.state_message()["recording"], what="the discard")
    assert controller.state_message()["episodes"] == 0


def test_gizmo_drag_drives_the_target_at_the_speed_limit(studio):
    import viser

    _, controller, rig = studio
    gizmo, client = rig["gizmos"][0], rig["clients"][0]
    start = np.array(controller.state_message()["ee_target"])
    goal = start + np.array([0.0, 0.0, -0.1])
    for phase in ("start", "update", "end"):
        if phase == "update":
            gizmo.position = tuple(goal)
        for cb in gizmo._impl_aux.update_cb:  # what viser does when the client drags
            cb(viser.TransformControlsEvent(client=client, client_id=client.client_id, target=gizmo, phase=phase))
    time.sleep(0.25)
    partway = np.array(controller.state_message()["ee_target"])
    assert 0.0 < start[2] - partway[2] < 0.1  # moving, not jumping: <= 0.025 m a tick
    wait_for(lambda: abs(controller.state_message()["ee_target"][2] - goal[2]) < 1e-3, what="the goal")
    time.sleep(0.6)
    assert controller.state_message()["ee_position"][2] == pytest.approx(goal[2], abs=0.01)
    assert np.allclose(gizmo.position, controller.state_message()["ee_target"], atol=2e-3)  # follows after


def test_status_text_shows_counter_target_and_success():
    state = {"task": "pour", "seed": 2, "instruction": "pour the bowl into the pan", "episodes": 3,
             "target_episodes": 40, "recording": True, "steps": 12, "success": True, "gripper_closed": False,
             "gripper": 0.08, "problem": None}
    text = status_markdown(state)
    assert "3 / 40" in text and "12 steps" in text and "**yes**" in text
