"""`lan-o3dp studio` (start the studio) and `lan-o3dp bench studio` (scene updates in a browser).

    lan-o3dp studio [--task pour] [--port 8080] [--api-port 8000] [--host 127.0.0.1]
    lan-o3dp bench studio --json [--seconds 20] [--side-processes auto|on|off] [--no-page]

The benchmark starts a studio, opens it in headless Chromium (Playwright, Debian's
``/usr/bin/chromium``), starts the two side-by-side rollouts (with the denoising
animation) and counts, **in the page**, the viser websocket messages that carry scene
updates per second, together with the policy's inferences in the same window.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from studio.cli import CliError, add_backend_flag, add_json_flag, add_side_processes_flag, emit, side_processes


def _studio(args: argparse.Namespace) -> int:
    import sim

    if args.task not in sim.task_names():
        raise CliError(f"no task named {args.task!r}; tasks: {', '.join(sim.task_names())}")
    for name in ("port", "api_port"):
        value = getattr(args, name)
        if not 1 <= value <= 65535:
            raise CliError(f"--{name.replace('_', '-')} must be a TCP port 1..65535, got {value}")
    if args.port == args.api_port:
        raise CliError(f"--port and --api-port must differ, both are {args.port}")
    from studio.web.app import Studio

    from studio.web.api import make_token, weak_token_reason
    from studio.web.app import LOCALHOSTS

    token = make_token()
    weak = weak_token_reason(token, args.host, LOCALHOSTS)
    if weak:
        raise CliError(weak)
    studio = Studio(args.task, host=args.host, port=args.port, api_port=args.api_port, token=token, data=args.data,
                    backend=args.backend, side_processes=side_processes(args.side_processes),
                    environment_map=_environment_map(args.environment_map))
    print(studio.banner(), flush=True)
    studio.serve_forever()
    return 0


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]

# Counts, in the page, the message batches viser's websocket worker hands to the client:
# every batch that holds at least one non-GUI (scene) message is one scene update received;
# batches that move the robots' links are counted apart (a reset re-sends meshes in several batches).
COUNTER_JS = """
(() => {
  window.__viserFrames = 0; window.__viserBatches = 0; window.__viserMessages = 0;
  window.__viserNodes = new Set(); window.__viserRemoved = new Set(); window.__viserRobotFrames = 0;
  window.__rafFrames = 0;  // frames the page draws (requestAnimationFrame callbacks)
  const tick = () => { window.__rafFrames += 1; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  const Native = window.Worker;
  window.Worker = function(url, options) {
    const worker = new Native(url, options);
    worker.addEventListener('message', (event) => {
      const data = event.data;
      if (!data || data.type !== 'message_batch') return;
      window.__viserBatches += 1;
      window.__viserMessages += data.messages.length;
      let robot = false;
      for (const m of data.messages) {
        if (!m.name) continue;
        const name = String(m.name);
        if (String(m.type) === 'RemoveSceneNodeMessage') { window.__viserRemoved.add(name); continue; }
        window.__viserRemoved.delete(name);
        window.__viserNodes.add(name);
        if (name.includes('/robot/')) robot = true;
      }
      if (robot) window.__viserRobotFrames += 1;
      if (data.messages.some((m) => !String(m.type).startsWith('Gui'))) window.__viserFrames += 1;
    });
    return worker;
  };
  window.Worker.prototype = Native.prototype;
})();
"""


def measure_page_updates(url: str | None, studio: Any, seconds: float, *, warmup: float = 4.0,
                         viewport: tuple[int, int] = (1280, 800), speed: float = 1.0) -> dict[str, Any]:
    """Open ``url`` in headless Chromium and count scene messages per second received by the
    page, beside the loop's own figures; ``url=None``: the loop's figures with no page open.
    ``speed``: the runner's (1 real time, 0 as fast as possible)."""
    import contextlib
    import time

    counters = "[window.__viserFrames, window.__viserMessages, window.__viserRobotFrames, window.__rafFrames]"
    with contextlib.ExitStack() as stack:
        page = None
        if url is not None:
            from playwright.sync_api import sync_playwright

            p = stack.enter_context(sync_playwright())
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            stack.callback(browser.close)
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.add_init_script(COUNTER_JS)
            page.goto(url)
            page.wait_for_function("[...window.__viserNodes].some((n) => n.startsWith('/side0/robot/'))",
                                   timeout=120_000)
        studio.runner.auto_reset = True  # a finished episode moves on to the next seed
        studio.runner.speed = speed
        studio.runner.start()
        time.sleep(warmup)
        f0, b0, r0, d0 = page.evaluate(counters) if page else (0, 0, 0, 0)
        i0, s0, t0 = studio.state.loop.n_inferences, studio.state.control_steps_total, time.perf_counter()
        e0, w0 = studio.state.seed, dict(studio.state.loop.seconds)
        time.sleep(seconds)
        f1, b1, r1, d1 = page.evaluate(counters) if page else (0, 0, 0, 0)
        i1, s1, t1 = studio.state.loop.n_inferences, studio.state.control_steps_total, time.perf_counter()
        e1, w1 = studio.state.seed, dict(studio.state.loop.seconds)
    wall = t1 - t0
    side_steps = max(w1["side_steps"] - w0["side_steps"], 1)
    inferences = max(i1 - i0, 1)
    steps = s1 - s0
    sim_seconds = steps * studio.state.loop.sides[0].env.dt
    rate = (lambda x: round(x / wall, 2)) if page else (lambda x: None)  # noqa: E731
    return {"page": page is not None, "page_updates_per_s": rate(f1 - f0), "page_frames_drawn_per_s": rate(d1 - d0),
            "control_steps_per_s_per_side": round(steps / wall, 3), "real_time_factor": round(sim_seconds / wall, 3),
            "inference_ms": round(1000 * (w1["inference"] - w0["inference"]) / inferences, 1),
            "physics_ms_per_step": round(1000 * (w1["physics"] - w0["physics"]) / side_steps, 1),
            "render_ms_per_step": round(1000 * (w1["observe"] - w0["observe"]) / side_steps, 1),
            "page_robot_pose_updates_per_s": rate(r1 - r0), "page_messages_per_s": rate(b1 - b0),
            "inferences": i1 - i0, "inferences_per_s": round((i1 - i0) / wall, 3),
            "control_steps_per_s": round((s1 - s0) / wall, 3), "episodes_started": e1 - e0,
            "seconds": round(wall, 2)}


def _bench(args: argparse.Namespace) -> int:
    import os
    import platform

    from studio.web.app import Studio, free_port

    if args.page and not os.path.exists(CHROMIUM):
        raise CliError(f"the benchmark needs Debian's Chromium at {CHROMIUM} (apt-get install chromium)")
    if args.seconds <= 0:
        raise CliError(f"--seconds must be positive, got {args.seconds}")
    if not (args.speed >= 0 and math.isfinite(args.speed)):
        raise CliError(f"--speed must be 0 (as fast as possible) or a positive factor of real time, got {args.speed}")
    studio = Studio(args.task, port=free_port(), api_port=free_port(), teleop=False, scene_hz=args.scene_hz, quiet=True,
                    backend=args.backend, side_processes=side_processes(args.side_processes),
                    environment_map=_environment_map(args.environment_map))
    try:
        studio.start_background()
        if not studio.ready.wait(180):  # the warm-up (the parser's model, the backend's loop) is not measured
            raise CliError("the studio's warm-up did not finish within 180 s; nothing was measured")
        result = measure_page_updates(studio.viewer_url if args.page else None, studio, args.seconds,
                                      viewport=(args.width, args.height), speed=args.speed)
        result.update({
            "task": args.task, "viewport": [args.width, args.height] if args.page else None, "target_updates_per_s": 20,
            "meets_target": result["page_updates_per_s"] >= 20 if args.page else None,
            "policy": studio.state.source.label, "guidance": studio.state.guidance.to_dict(),
            "sides": 2, "denoising_animation": True, "speed": args.speed, "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
            "runner_real_time_factor": round(studio.runner.real_time_factor, 3), "backend": studio.state.loop.backend,
            "side_processes": studio.state.side_processes, "environment_map": args.environment_map,
            "server_scene_hz_setting": args.scene_hz, "server_update_ms": round(studio.scene.update_ms, 2),
        })
    finally:
        studio.close()
    page = (f"scene updates received by the page: {result['page_updates_per_s']} /s (target >= 20), frames drawn "
            f"{result['page_frames_drawn_per_s']} /s; " if args.page else "no page open; ")
    text = (f"{page}{result['control_steps_per_s_per_side']} control steps /s a side "
            f"(real-time factor {result['real_time_factor']}), inference {result['inference_ms']} ms, physics "
            f"{result['physics_ms_per_step']} ms and render {result['render_ms_per_step']} ms a step")
    emit(args, result, text)
    return 0


# viser's image-based lighting maps; "none" (the default) lights the scene with its lights alone
ENVIRONMENT_MAPS = ("none", "apartment", "city", "dawn", "forest", "lobby", "night", "park", "studio", "sunset",
                    "warehouse")


def _environment_map(name: str) -> str | None:
    return None if name == "none" else name


def add_environment_map_flag(parser: Any) -> None:
    parser.add_argument("--environment-map", choices=ENVIRONMENT_MAPS, default="none",
                        help="image-based lighting in the page (default none: in software WebGL, a laptop with no GPU "
                             "driver or a remote desktop, the running page draws about 4x the frames without one; city "
                             "is the map the page drew before this option)")


def register(commands: Any, bench: Any) -> None:
    """Add ``studio`` and ``bench studio``."""
    p = commands.add_parser("studio", help="start the browser studio (viser scene + HTTP API)")
    p.add_argument("--task", default="pour", help="task both sides run at start (default pour)")
    p.add_argument("--port", type=int, default=8080, help="viser port (default 8080)")
    p.add_argument("--api-port", type=int, default=8000, help="HTTP API port (default 8000)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1; others print a warning)")
    p.add_argument("--data", default=None, help="folder for demos, recordings and training runs (default "
                                                "$LAN_O3DP_DATA, else ~/.local/share/lan-o3dp; never the current folder)")
    add_backend_flag(p)
    add_side_processes_flag(p)
    add_environment_map_flag(p)
    p.set_defaults(handler=_studio)

    b = bench.add_parser("studio", help="scene updates per second received by a headless Chromium page")
    b.add_argument("--task", default="pour")
    b.add_argument("--seconds", type=float, default=20.0, help="measuring window (after a warm-up)")
    b.add_argument("--scene-hz", type=float, default=30.0, help="the studio's scene update rate")
    b.add_argument("--width", type=int, default=1280, help="browser viewport width (px)")
    b.add_argument("--height", type=int, default=800, help="browser viewport height (px)")
    b.add_argument("--speed", type=float, default=1.0,
                   help="the runner's speed, as the studio's Speed menu sets it: 1 real time (default; a step "
                        "without an inference waits out its 100 ms, so the factor stays at or under 1), 0 as "
                        "fast as possible (what the loop can sustain)")
    add_backend_flag(b)
    add_side_processes_flag(b)
    add_environment_map_flag(b)
    b.add_argument("--no-page", dest="page", action="store_false",
                   help="measure the loop with no browser page open (what the studio does with its cores to itself)")
    add_json_flag(b)
    b.set_defaults(handler=_bench)
