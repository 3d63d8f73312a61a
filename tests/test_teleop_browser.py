"""The device page in Debian's Chromium (Playwright): keys pressed in the page move the arm
server-side, Space closes the gripper, Enter / Backspace record and discard, and the page
reports WebHID availability.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from studio.cli.studio import CHROMIUM as CHROMIUM_PATH, CHROMIUM_ARGS
from _teleop_server import TOKEN, serve, wait_for
from studio.teleop.controller import TeleopController

CHROMIUM = Path(CHROMIUM_PATH)
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed"),
]



@pytest.fixture(scope="module")
def page(tmp_path_factory):
    playwright = pytest.importorskip("playwright.sync_api")
    store = tmp_path_factory.mktemp("teleop-browser") / "{task}.zarr"
    controller = TeleopController("reach_target", store_path=store, durable=False).start()
    with serve(controller, static=True) as address, playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        pg = browser.new_page()
        pg.goto(f"http://{address}/device.html?token={TOKEN}")
        pg.wait_for_function("document.getElementById('connection').textContent === 'connected'", timeout=10_000)
        yield pg, controller
        browser.close()
    controller.close()


def test_page_reports_webhid_availability(page):
    pg, _ = page
    hid = pg.locator("#webhid")
    assert hid.get_attribute("data-available") == "true"  # 127.0.0.1 is a secure context
    assert "WebHID available" in hid.inner_text()
    assert pg.locator("#connect-spacemouse").is_enabled()
    assert "token" not in pg.url  # moved out of the address bar once read


def test_held_key_moves_the_arm_server_side(page):
    pg, controller = page
    start = np.array(controller.state_message()["ee_position"])
    pg.locator("body").click(position={"x": 5, "y": 5})
    pg.keyboard.down("KeyW")  # +x
    time.sleep(1.0)
    pg.keyboard.up("KeyW")
    time.sleep(0.3)  # past the watchdog and the arm's settling
    released = np.array(controller.state_message()["ee_position"])
    time.sleep(0.5)
    moved = np.array(controller.state_message()["ee_position"]) - start
    # 0.25 m/s for about a second: 0.2-0.25 m on a quiet machine. The page repeats the held key's
    # twist and the watchdog stops the arm when the repeats lag, so a loaded machine moves it
    # less (0.135 m in a full suite run beside two busy processes).
    assert 0.05 < moved[0] < 0.35, f"W held for 1 s moved the arm {moved}"
    assert abs(moved[1]) < 0.03 and abs(moved[2]) < 0.03
    assert np.linalg.norm(moved + start - released) < 0.015, "the arm went on moving after the key was released"
    # The page shows what the server says.
    wait_for(lambda: abs(float(pg.locator("#ee").get_attribute("data-x")) - controller.state_message()["ee_position"][0]) < 0.01,
             what="the page to show the new position")


def test_space_toggles_the_gripper_and_enter_backspace_record(page):
    pg, controller = page
    assert not controller.state_message()["gripper_closed"]
    pg.keyboard.press("Space")
    wait_for(lambda: controller.state_message()["gripper_closed"], what="the gripper to close")
    pg.keyboard.press("Enter")
    wait_for(lambda: controller.state_message()["recording"], what="recording to start")
    wait_for(lambda: pg.locator("#recording").get_attribute("data-recording") == "true", what="the page to show it")
    time.sleep(0.4)
    pg.keyboard.press("Backspace")
    wait_for(lambda: not controller.state_message()["recording"], what="the discard")
    assert controller.state_message()["episodes"] == 0
    wait_for(lambda: "discarded" in pg.locator("#last-record").inner_text(), what="the page to show the discard")


def test_page_streams_twists_at_30_hz_or_more(page):
    pg, controller = page
    counted = []
    original = controller.apply

    def counting(message, **kw):
        counted.append(time.monotonic())
        return original(message, **kw)

    controller.apply = counting  # the route looks the method up per message
    try:
        time.sleep(1.5)
    finally:
        del controller.apply
    window = [t for t in counted if t > counted[0] + 0.25] if counted else []
    rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
    assert rate >= 30, f"the page sent {rate:.1f} messages per second"
    assert "sending" in pg.locator("#rates").inner_text()
