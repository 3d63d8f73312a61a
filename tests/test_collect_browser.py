"""The studio's /collect page in Debian's Chromium (Playwright): the 3-D view beside the device
page, the token typed once, the end-effector gizmo for the controller only, and teleop keys
pressed in the 3-D view driving the arm instead of viser's camera.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from policy import PolicyConfig
from studio.cli.studio import CHROMIUM, CHROMIUM_ARGS, COUNTER_JS
from studio.web.app import Studio, default_env_factory, free_port
from tests._wait import poll as _poll

pytestmark = [pytest.mark.browser, pytest.mark.slow]
TOKEN = "collect-browser-token"
TINY = PolicyConfig(task="pour", unet_preset="micro", n_points=64, encoder_dim=16)
GIZMO = "/teleop/ee_target"


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"Debian's Chromium is not installed at {CHROMIUM}")
    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=True, policy_config=TINY,
               shipped=False, env_factory=default_env_factory(n_points=64, image_size=(64, 64)), scene_hz=10,
               data=tmp_path_factory.mktemp("collect-data"), quiet=True)
    if s.teleop is None:
        s.close()
        pytest.fail("the studio started without teleop")
    s.start_background()
    yield s
    s.close()




def _frame(page, path: str):
    found = []
    assert _poll(lambda: found.extend(f for f in page.frames if path in f.url) or found), f"no {path} frame"
    return found[0]


def test_collect_takes_the_token_once_and_keys_in_the_3d_view_drive_the_arm(studio) -> None:
    from playwright.sync_api import sync_playwright

    teleop = studio.teleop
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.set_default_timeout(90_000)  # software WebGL on a loaded 2-core machine: every action is slow
            page.add_init_script(COUNTER_JS)  # every frame: the view's scene nodes are counted
            page.goto(f"{studio.api_url}/collect?token={TOKEN}")
            assert "token" not in page.url, "the token stayed in the address bar"
            device = _frame(page, "/device/")
            device.wait_for_function("document.getElementById('connection').textContent === 'connected'")  # the device frame got the token from the tab
            assert device.locator("#token").input_value() == TOKEN

            view = _frame(page, "/viser/")
            view.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))", )
            view.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach((b) => b.click())")
            # a viewer gets no gizmo; the controller does, in its own scene
            assert not view.evaluate(f"window.__viserNodes.has('{GIZMO}')"), "a viewer was sent the teleop gizmo"
            view.locator("xpath=//label[normalize-space()='Control token']/following::input[1]").first.fill(TOKEN)
            view.get_by_role("button", name="Unlock controls").click()
            view.get_by_text("Teleoperation").first.wait_for()
            assert _poll(lambda: view.evaluate(f"window.__viserNodes.has('{GIZMO}')"), 60), "no gizmo after unlocking"
            panel = next(pn for pn in studio.panels.clients.values() if pn.authorised)
            assert panel.ee_gizmo is not None and not panel.ee_gizmo.visible  # Deploy mode: hidden

            studio.state.mode = "Collect"  # as the Mode dropdown does
            studio.scene.set_mode("Collect")
            assert _poll(lambda: panel.ee_gizmo.visible, 60), "the gizmo is not shown while collecting"

            # W with the 3-D view focused: the arm moves forward (+x), as on the device page (at
            # 0.25 m/s while messages arrive; software WebGL starves the stream to a few Hz here)
            start = np.array(teleop.state_message()["ee_position"])
            page.locator("#view").click(position={"x": 120, "y": 600})  # the table, clear of viser's panel
            moved = {}

            def arm_moved() -> bool:
                moved["d"] = np.array(teleop.state_message()["ee_position"]) - start
                return moved["d"][0] > 0.02  # under load the device frame streams in bursts

            # held until the arm has moved: a starved stream (a message every second or so under
            # load) drives each message's 70 ms watchdog only, never the gaps between them
            page.keyboard.down("KeyW")
            try:
                held = _poll(arm_moved, 30)
            finally:
                page.keyboard.up("KeyW")
            assert held, f"W in the 3-D view moved the arm by {moved.get('d')}"
            assert abs(moved["d"][1]) < 0.03 and abs(moved["d"][2]) < 0.03
        finally:
            browser.close()
    # the client left: its teleop listeners (panel status, gizmo follow) went with it
    assert _poll(lambda: not studio.panels.clients, 60), "the client's panel outlived the page"
    assert teleop.remove_listeners(panel.listener_owner) == 0
