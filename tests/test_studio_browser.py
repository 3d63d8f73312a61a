"""End-to-end: the studio in Debian's Chromium (Playwright): render, unlock, rho slider, instruction.

The screenshot is saved to the test's tmp dir (``studio.png``) to be looked at.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from policy import PolicyConfig
from studio.cli.studio import CHROMIUM, CHROMIUM_ARGS, COUNTER_JS
from studio.web.app import Studio, default_env_factory, free_port
from tests._wait import poll as _poll

pytestmark = [pytest.mark.browser, pytest.mark.slow]
TOKEN = "browser-token"
TINY = PolicyConfig(task="pour", unet_preset="micro", n_points=64, encoder_dim=16)


@pytest.fixture(scope="module")
def studio():
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"Debian's Chromium is not installed at {CHROMIUM}")
    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=False, policy_config=TINY, shipped=False,
               env_factory=default_env_factory(n_points=64, image_size=(64, 64)), scene_hz=10)
    s.state.set_guidance(s.state.guidance.replace(steps=4))
    s.start_background()
    yield s
    s.close()




def _input(page, label: str):
    """The text input (or text area) of a viser control with this label (viser's labels carry no ``for``)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/following::*[self::input or self::textarea][1]").first


def test_studio_in_chromium(studio, tmp_path) -> None:
    import httpx
    from PIL import Image
    from playwright.sync_api import sync_playwright

    api = studio.api_url
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.set_default_timeout(90_000)  # software WebGL on a loaded 2-core machine: screenshots and clicks are slow
            page.add_init_script(COUNTER_JS)
            page.goto(f"{api}/")  # redirects to viser's client on our origin, pointed at the viser websocket
            # The robot's meshes reached the page, then let the renderer draw them.
            page.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))",
                                   timeout=90_000)
            page.get_by_text("UNTRAINED POLICY").first.wait_for(timeout=30_000)
            # viser's software-WebGL notice: dismissed from the page's own script, since a click
            # through Playwright waits for the sliding notification to hold still (it timed out
            # under load on another machine).
            page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach((b) => b.click())")
            shot = tmp_path / "studio.png"

            def drawn() -> bool:  # the scene fades in: wait for the drawing, not a fixed time
                page.screenshot(path=str(shot))
                pixels = np.asarray(Image.open(shot).convert("RGB"))[:, :700]
                return len(np.unique(pixels.reshape(-1, 3), axis=0)) > 500

            assert _poll(drawn, 60), "the 3-D view looks empty"

            # A viewer has no guidance controls; the token unlocks them.
            assert page.get_by_role("slider").count() == 0
            _input(page, "Control token").fill(TOKEN)
            page.get_by_role("button", name="Unlock controls").click()
            page.get_by_text("rho (m)").first.wait_for(timeout=30_000)

            rho0 = httpx.get(f"{api}/api/guidance").json()["rho"]
            thumb = page.get_by_role("slider").first  # rho: the first slider of the panels
            thumb.evaluate("(e) => e.scrollIntoView({block: 'center'})")  # not at the panel's edge, where a drag slips
            box = thumb.bounding_box()
            x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.move(x + 25, y, steps=5)  # drag right
            page.mouse.up()
            assert _poll(lambda: httpx.get(f"{api}/api/guidance").json()["rho"] > rho0 + 0.004), \
                "moving the rho slider did not change the server's guidance"

            text = "pour the bowl into the pan and keep away from the box"
            box = _input(page, "Instruction")
            box.fill(text)
            box.press("Enter")
            page.get_by_role("button", name="Parse and run").click()
            page.get_by_text("targets bowl, pan").first.wait_for(timeout=60_000)
            assert studio.state.plan is not None and "box" in studio.state.plan["obstacles"]
            assert _poll(lambda: studio.state.loop.control_step > 0, 60), "the policy did not run after the plan"
            page.screenshot(path=str(tmp_path / "studio_running.png"))
        finally:
            browser.close()


@pytest.fixture(scope="module")
def shipped_studio():
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"Debian's Chromium is not installed at {CHROMIUM}")
    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=False, shipped=True,
               env_factory=default_env_factory(n_points=256, image_size=(64, 64)), scene_hz=10)
    s.start_background()
    yield s
    s.close()


def _unlock(page, api: str) -> None:
    page.goto(f"{api}/")
    page.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))", timeout=90_000)
    page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach((b) => b.click())")
    _input(page, "Control token").fill(TOKEN)
    page.get_by_role("button", name="Unlock controls").click()
    page.get_by_text("rho (m)").first.wait_for(timeout=30_000)


def _shown(page, label: str) -> float:
    return float(_input(page, label).input_value())


def _box(page, label: str):
    """The visible text box of a viser slider or number control with this label."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/following::input[not(@type='hidden')][1]").first


def test_after_a_task_switch_and_a_reload_the_panel_works_and_shows_the_numbers_in_use(shipped_studio) -> None:
    import httpx
    from playwright.sync_api import sync_playwright

    studio, api = shipped_studio, shipped_studio.api_url
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.set_default_timeout(90_000)  # software WebGL on a loaded 2-core machine: screenshots and clicks are slow
            page.add_init_script(COUNTER_JS)
            _unlock(page, api)
            studio.state.set_task("brush")  # as the Task dropdown does; brush calibrates rho at 0.3 m
            assert _poll(lambda: httpx.get(f"{api}/api/rollouts/state").json()["task"] == "brush")
            page.reload()
            page.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))", timeout=90_000)
            page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach((b) => b.click())")
            _input(page, "Control token").fill(TOKEN)
            page.get_by_role("button", name="Unlock controls").click()
            # the whole panel was built: its last guidance control is there
            page.get_by_text("fill behind obstacles").first.wait_for(timeout=30_000)
            g = httpx.get(f"{api}/api/guidance").json()
            for label, field in (("rho (m)", "rho"), ("Q* (m)", "q_star"), ("steps", "steps"), ("margin (m)", "margin"),
                                 ("smoothness", "smooth")):
                assert _shown(page, label) == pytest.approx(g[field], abs=1e-6), f"{label} on screen is not the {field} in use"
            # a value typed past the slider's end is applied and stays, not clamped at the next edit
            box = _box(page, "rho (m)")
            box.fill("0.75")
            box.press("Enter")
            assert _poll(lambda: abs(httpx.get(f"{api}/api/guidance").json()["rho"] - 0.75) < 1e-9), "typed rho not applied"
            steps = _box(page, "steps")
            steps.fill("12")
            steps.press("Enter")
            assert _poll(lambda: httpx.get(f"{api}/api/guidance").json()["steps"] == 12)
            panel = next(pn for pn in studio.panels.clients.values() if pn.authorised)
            assert _poll(lambda: panel.controls["scrub"].max == 12), "the denoising-step scrubber does not span 12 steps"
            assert httpx.get(f"{api}/api/guidance").json()["rho"] == pytest.approx(0.75)
            # the rollout buttons act: start, then Reset clears the last episode's trail at once
            page.get_by_role("button", name="Start").click()
            assert _poll(lambda: studio.state.loop.control_step >= 3, 90), "Start did nothing"
            assert _poll(lambda: page.evaluate("window.__viserNodes.has('/side0/trail')"), 30)
            page.get_by_role("button", name="Reset").click()
            assert _poll(lambda: studio.state.loop.control_step == 0, 30), "Reset did nothing"
            assert _poll(lambda: page.evaluate("window.__viserRemoved.has('/side0/trail')"), 30), \
                "the last episode's trail is still drawn after Reset"
        finally:
            browser.close()
