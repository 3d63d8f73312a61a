"""What the studio's page costs to draw in software WebGL (headless Chromium, SwiftShader).

    python experiments/page_frames.py --json docs/results/page_frames.json

Two parts, each in headless Chromium at 1280x800 on this machine:

1. The studio (pour, the shipped policy) with its page open, at rest and then running, with one
   kind of scene update after another turned off (cumulatively, in the order of ``--order``).
   Per case: the frames the page drew a second (requestAnimationFrame callbacks), the viser
   messages it got a second, and the studio's control steps a second.
2. A bare viser page with two tables and two moving Pandas (the studio's decimated ones,
   updated at 30 Hz) and its variants: nothing moving, twenty moving boxes instead of the
   robots, the robot meshes cut to 200 triangles, a fixed pixel ratio of 1 or 0.25 (viser
   otherwise lowers it itself when frames are slow), no environment map. ``--environment-map``
   (default city) is the map of every case but that one.

Not a test and not a benchmark of the product: it says where the page's frame time goes.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studio.cli.studio import CHROMIUM, CHROMIUM_ARGS, COUNTER_JS  # noqa: E402

VIEWPORT = {"width": 1280, "height": 800}
ORDER = ("robot", "plan", "trail", "clouds", "labels", "objects", "panels")
BARE = ((), ("still",), ("boxes",), ("triangles200",), ("dpr1",), ("dpr0.25",), ("noenv",))


def _rates(page: Any, seconds: float, steps: Callable[[], int] = lambda: 0) -> dict[str, float]:
    f0, m0, s0, t0 = (page.evaluate("window.__rafFrames"), page.evaluate("window.__viserMessages"), steps(),
                      time.perf_counter())
    time.sleep(seconds)
    dt = time.perf_counter() - t0
    return {"frames_per_s": round((page.evaluate("window.__rafFrames") - f0) / dt, 2),
            "messages_per_s": round((page.evaluate("window.__viserMessages") - m0) / dt, 1),
            "control_steps_per_s": round((steps() - s0) / dt, 2)}


def _turn_off(studio: Any, what: str) -> None:
    """Stop one kind of scene update in a running studio (monkeypatched on its scene)."""
    scene, none = studio.scene, (lambda *a, **k: None)
    if what == "robot":
        scene._interpolate_robot = none
    elif what == "plan":
        for n in scene.sides:
            n.update_plan = n.update_sampled = none
    elif what == "trail":
        for n in scene.sides:
            n.update_trail = none
    elif what == "clouds":
        for n in scene.sides:
            n.update_clouds = n.update_guidance = none
    elif what == "labels":
        scene.side_text = lambda i, inference=None: "fixed"
    elif what == "objects":
        for n in scene.sides:
            n.update_objects = none
    elif what == "panels":
        studio.panels.close()
    else:
        raise ValueError(f"unknown update kind {what!r}; one of {', '.join(ORDER)}")


def studio_cases(order: tuple[str, ...], seconds: float, environment_map: str | None) -> list[dict[str, Any]]:
    from playwright.sync_api import sync_playwright

    from studio.web.app import Studio, free_port

    studio = Studio("pour", port=free_port(), api_port=free_port(), token="page-frames", teleop=False, shipped=True,
                    environment_map=environment_map)
    studio.start_background()
    rows = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.add_init_script(COUNTER_JS)
            page.goto(f"{studio.api_url}/")
            page.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))",
                                   timeout=120_000)
            time.sleep(8)
            steps = lambda: studio.state.control_steps_total  # noqa: E731
            rows.append({"case": "at rest", **_rates(page, seconds, steps)})
            studio.runner.auto_reset = True
            studio.runner.start()
            time.sleep(4)
            rows.append({"case": "running", **_rates(page, seconds, steps)})
            off: list[str] = []
            for what in order:
                _turn_off(studio, what)
                off.append(what)
                time.sleep(3)
                rows.append({"case": "running, off: " + ", ".join(off), **_rates(page, seconds, steps)})
            browser.close()
    finally:
        studio.close()
    return rows


def bare_case(variant: tuple[str, ...], seconds: float, environment_map: str | None, port: int = 8766) -> dict[str, Any]:
    import viser
    from playwright.sync_api import sync_playwright
    from viser.extras import ViserUrdf

    from studio.web.scene import panda_urdf

    server = viser.ViserServer(port=port, verbose=False)
    server.scene.set_up_direction("+z")
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)  # as the studio
    server.scene.configure_environment_map(hdri=None if "noenv" in variant else environment_map)
    movers: list[Callable[[float], None]] = []
    for i in range(2):
        server.scene.add_frame(f"/s{i}", show_axes=False, position=(0.0, 1.5 * i, 0.0))
        server.scene.add_box(f"/s{i}/table", color=(200, 190, 170), dimensions=(1.3, 1.5, 0.05),
                             position=(0.45, 0.0, -0.025))
        if "boxes" in variant:
            boxes = [server.scene.add_box(f"/s{i}/b{j}", color=(200, 100, 100), dimensions=(0.05, 0.05, 0.1),
                                          position=(0.1 * j, 0.0, 0.3)) for j in range(10)]

            def move(a: float, boxes: list = boxes) -> None:
                for j, b in enumerate(boxes):
                    b.position = (0.1 * j, a, 0.3)
        else:
            robot = ViserUrdf(server, panda_urdf(200 if "triangles200" in variant else 1000),
                              root_node_name=f"/s{i}/robot")

            def move(a: float, robot: Any = robot) -> None:
                robot.update_cfg(np.array([a, 0.0, 0.0, -1.5, 0.0, 1.5, 0.8, 0.04]))
        movers.append(move)

    @server.on_client_connect
    def _(client: Any) -> None:  # the studio's camera
        client.camera.position = (2.8, 0.75, 1.5)
        client.camera.look_at = (0.3, 0.75, 0.05)
        client.camera.up_direction = (0.0, 0.0, 1.0)

    stop = threading.Event()

    def loop() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            for move in movers:
                move(0.3 * np.sin(k / 10))
            time.sleep(1 / 30)

    if "still" not in variant:
        threading.Thread(target=loop, daemon=True).start()
    dpr = next((w[3:] for w in variant if w.startswith("dpr")), None)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.add_init_script(COUNTER_JS)
            page.goto(f"http://127.0.0.1:{port}/" + (f"?fixedDpr={dpr}" if dpr else ""))
            time.sleep(10)
            row = {"case": "bare page: " + (", ".join(variant) or "two moving Pandas"), **_rates(page, seconds)}
            browser.close()
    finally:
        stop.set()
        server.stop()
    row.pop("control_steps_per_s")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--seconds", type=float, default=12.0, help="measuring window of each case")
    ap.add_argument("--order", default=",".join(ORDER), help="update kinds to turn off, in order")
    ap.add_argument("--no-studio", action="store_true", help="the bare-page cases only")
    ap.add_argument("--environment-map", default="city",
                    help="viser's map for the studio and the bare pages (default city, what viser's page draws when "
                         "it is given none, as the studio did before it chose none; 'none' for no map)")
    ap.add_argument("--bare", help="bare-page variants to run, ';'-separated, words ','-separated")
    args = ap.parse_args()
    env = None if args.environment_map == "none" else args.environment_map
    rows = [] if args.no_studio else studio_cases(tuple(args.order.split(",")), args.seconds, env)
    for row in rows:
        print(json.dumps(row), flush=True)
    variants = BARE if args.bare is None else [tuple(w for w in v.split(",") if w) for v in args.bare.split(";")]
    for variant in variants:
        rows.append(bare_case(variant, args.seconds * 2 / 3, env))
        print(json.dumps(rows[-1]), flush=True)
    doc = {"date": time.strftime("%Y-%m-%d %H:%M"), "viewport": VIEWPORT, "environment_map": args.environment_map,
           "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
