"""The studio's HTTP API and control token (FastAPI TestClient), and viser GUI hijack attempts."""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from policy import PolicyConfig
from studio.web.api import RedactTokens, make_check_token
from studio.web.app import Studio, default_env_factory, free_port
from tests._viewer import viewer
from tests._wait import poll as _wait

TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TINY = PolicyConfig(task="pour", unet_preset="micro", n_points=64, encoder_dim=16)


@pytest.fixture(scope="module")
def studio():
    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=False, policy_config=TINY, shipped=False,
               env_factory=default_env_factory(n_points=64, image_size=(64, 64)), scene_hz=20)
    s.state.set_guidance(s.state.guidance.replace(steps=4))
    yield s
    s.close()


@pytest.fixture(scope="module")
def http(studio):
    with TestClient(studio.api) as client:
        yield client




def test_read_endpoints_answer_viewers(http, studio) -> None:
    health = http.get("/api/health").json()
    assert health["status"] == "ok" and health["task"] == "pour"
    assert health["untrained"] is True and "UNTRAINED" in health["policy"]
    # auto was timed at start: the faster of the f32 backends that import runs, and says so
    timings = health["backend_forward_ms"]
    assert "onnx-loop" in timings and health["backend"] == min(timings, key=timings.get)
    assert "pour" in http.get("/api/tasks").json()["tasks"]
    skills = {s["name"]: s for s in http.get("/api/policies").json()["skills"]}
    assert skills["pour"]["targets"] == ["bowl", "pan"]
    assert http.get("/api/guidance").json()["steps"] == 4
    assert isinstance(http.get("/api/demos").json()["stores"], list)
    sides = http.get("/api/rollouts/state").json()["sides"]
    assert [s["label"] for s in sides] == ["guided", "unguided"]
    assert http.get("/docs").status_code == 200
    assert "viser" in http.get("/viser/").text.lower()
    page = http.get("/collect").text
    assert "/viser/?websocket=ws://" in page and "/device/" in page
    root = http.get("/", follow_redirects=False)
    assert root.status_code in (302, 307) and f"websocket=ws://" in root.headers["location"]


@pytest.mark.parametrize("method, path, body", [
    ("put", "/api/guidance", {"rho": 0.05}),
    ("post", "/api/instruction", {"text": "pour the bowl into the pan"}),
    ("post", "/api/rollouts", {"action": "start"}),
    ("post", "/api/rollouts", {"action": "reset", "seed": 3}),
])
def test_state_changing_calls_need_the_token(http, studio, method, path, body) -> None:
    before = http.get("/api/rollouts/state").json()
    for headers, code in (({}, 401), ({"Authorization": TOKEN}, 401), ({"Authorization": "Bearer wrong"}, 403)):
        r = getattr(http, method)(path, json=body, headers=headers)
        assert r.status_code == code, (path, headers, r.text)
        assert "token" in r.json()["detail"]
        if code == 401:  # no bearer token at all: say which scheme would do
            assert r.headers["www-authenticate"] == "Bearer"
    after = http.get("/api/rollouts/state").json()
    assert after["seed"] == before["seed"] and after["sides"][0]["guidance"] == before["sides"][0]["guidance"]
    assert studio.runner.running is False


def test_guidance_put_takes_effect_at_the_next_inference_and_history_carries_it(http, studio) -> None:
    r = http.put("/api/guidance", json={"rho": 0.031, "q_star": 0.12, "cost": "carried", "c_ob": "per_waypoint"},
                 headers=AUTH)
    assert r.status_code == 200 and r.json()["rho"] == pytest.approx(0.031) and r.json()["cost"] == "carried"
    assert r.json()["c_ob"] == "per_waypoint"
    assert http.get("/api/guidance").json()["q_star"] == pytest.approx(0.12)
    n = studio.state.loop.n_inferences
    assert http.post("/api/rollouts", json={"action": "step"}, headers=AUTH).status_code == 200
    assert _wait(lambda: studio.state.loop.n_inferences > n)
    hist = studio.state.loop.last_inference.result.history
    guided = [g for g in hist.guidance if g["mode"] != "none"]
    if guided:  # the guided side sees the obstacle
        assert guided[0]["rho"] == pytest.approx(0.031) and guided[0]["q_star"] == pytest.approx(0.12)
        assert guided[0]["cost"] == "carried" and guided[0]["c_ob"] == "per_waypoint"
    assert studio.state.loop.sides[0].guidance.rho == pytest.approx(0.031)
    assert studio.state.loop.sides[0].guidance.cost == "carried"
    http.put("/api/guidance", json={"cost": "ee", "c_ob": "once"}, headers=AUTH)


@pytest.mark.parametrize("body, word", [
    ('{"rho": NaN}', "rho"),
    ('{"rho": Infinity}', "rho"),
    ('{"q_star": -Infinity}', "q_star"),
    ('{"rho": -0.1}', "rho"),
    ('{"q_star": 5.0}', "q_star"),
    ('{"mode": "banana"}', "mode"),
    ('{"steps": 0}', "steps"),
    ('{"colour": "red"}', "colour"),
    ('{"cost": "arm"}', "cost"),
    ('{"c_ob": "all"}', "c_ob"),
])
def test_bad_guidance_is_422_and_the_running_rollout_continues(http, studio, body, word) -> None:
    assert http.post("/api/rollouts", json={"action": "start"}, headers=AUTH).status_code == 200
    before = http.get("/api/guidance").json()
    step0 = studio.state.loop.control_step
    r = http.put("/api/guidance", content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert word in r.json()["detail"]
    assert http.get("/api/guidance").json() == before
    assert studio.runner.running
    assert _wait(lambda: studio.state.loop.control_step > step0 or studio.state.loop.done), "the rollout stopped"
    http.post("/api/rollouts", json={"action": "pause"}, headers=AUTH)


def test_rollout_commands_validate_and_reset_with_seed(http, studio) -> None:
    assert http.post("/api/rollouts", json={"action": "fly"}, headers=AUTH).status_code == 422
    assert http.post("/api/rollouts", json={"action": "reset", "seed": -1}, headers=AUTH).status_code == 422
    r = http.post("/api/rollouts", json={"action": "reset", "seed": 5}, headers=AUTH)
    assert r.status_code == 200
    state = http.get("/api/rollouts/state").json()
    assert state["seed"] == 5 and state["control_step"] == 0 and not state["running"]


def test_instruction_gives_the_plan_and_bad_text_a_message(http, studio) -> None:
    r = http.post("/api/instruction", json={"text": "pour the bowl into the pan and keep away from the box"}, headers=AUTH)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["skill"] == "pour" and plan["targets"] == ["bowl", "pan"] and "box" in plan["obstacles"]
    bad = http.post("/api/instruction", json={"text": "fly me to the moon"}, headers=AUTH)
    assert bad.status_code == 422 and bad.json()["detail"]
    # the documented 422 body (schemathesis found this one without its `errors`)
    assert bad.json()["errors"] == [{"loc": ["body", "text"], "msg": bad.json()["detail"]}]
    assert http.post("/api/instruction", json={"text": ""}, headers=AUTH).status_code == 422


def test_token_is_redacted_from_logs_and_checked_in_constant_time() -> None:
    record = logging.LogRecord("uvicorn.access", logging.INFO, "", 0, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:1", "GET", "/ws/teleop?token=s3cret&x=1", "1.1", 101), None)
    RedactTokens().filter(record)
    assert "s3cret" not in record.getMessage() and "token=REDACTED&x=1" in record.getMessage()
    check = make_check_token("abc")
    assert check("abc") and not check("abd") and not check("") and not check(None)


def test_banner_warns_when_bound_beyond_loopback(studio) -> None:
    assert "WARNING" not in studio.banner() and TOKEN in studio.banner()
    studio.host = "0.0.0.0"
    try:
        text = studio.banner()
    finally:
        studio.host = "127.0.0.1"
    assert "WARNING" in text and "clear text" in text and "WebHID" in text


# ----- viser: a raw websocket client without the token changes nothing -----
# viser counts a client as connected after its first camera message (as a browser sends).
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [2.0, 0.0, 1.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 0.0, 1.0]}

async def _raw_client(port: int, messages: list[dict], *, linger: float = 1.0) -> None:
    import msgspec
    import viser
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        await asyncio.sleep(0.8)  # let the server register the client and send its GUI
        for m in messages:
            await ws.send(msgspec.msgpack.encode(m))
        end = time.monotonic() + linger
        while time.monotonic() < end:  # keep reading so the connection stays healthy
            try:
                await asyncio.wait_for(ws.recv(), timeout=0.1)
            except asyncio.TimeoutError:
                pass


def _slider_uuid(panel) -> str:
    return panel.controls["g_rho"]._impl.uuid


def test_raw_websocket_gui_updates_without_the_token_change_nothing(studio) -> None:
    port = studio.viser_port

    async def scenario() -> tuple[float, float]:
        import msgspec
        import viser
        import websockets

        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None) as owner_ws:
            await owner_ws.send(msgspec.msgpack.encode(CAMERA))
            for _ in range(100):
                if studio.panels.clients:
                    break
                await asyncio.sleep(0.1)
            await asyncio.sleep(0.5)
            owner = list(studio.panels.clients.values())[-1]
            # The owner enters the token through its own GUI (as a browser would).
            await owner_ws.send(msgspec.msgpack.encode(
                {"type": "GuiUpdateMessage", "uuid": owner.token_box._impl.uuid, "updates": {"value": TOKEN}}))
            await owner_ws.send(msgspec.msgpack.encode(
                {"type": "GuiUpdateMessage", "uuid": owner.unlock._impl.uuid, "updates": {"value": True}}))
            for _ in range(60):
                if owner.authorised and "g_rho" in owner.controls:
                    break
                await asyncio.sleep(0.1)
            assert owner.authorised
            rho_uuid = _slider_uuid(owner)
            rho0 = studio.state.guidance.rho
            # An intruder without the token: replays the owner's control id, guesses, clicks its unlock.
            await _raw_client(port, [
                {"type": "GuiUpdateMessage", "uuid": rho_uuid, "updates": {"value": 0.199}},
                {"type": "GuiUpdateMessage", "uuid": owner.unlock._impl.uuid, "updates": {"value": True}},
            ], linger=1.0)
            intruder_rho = studio.state.guidance.rho
            # The owner's own update does change it (the test can see a change).
            await owner_ws.send(msgspec.msgpack.encode(
                {"type": "GuiUpdateMessage", "uuid": rho_uuid, "updates": {"value": 0.123}}))
            for _ in range(40):
                if abs(studio.state.guidance.rho - 0.123) < 1e-9:
                    break
                await asyncio.sleep(0.1)
            return rho0, intruder_rho

    rho0, intruder_rho = asyncio.run(scenario())
    assert intruder_rho == pytest.approx(rho0), "a client without the token changed the guidance"
    assert studio.state.guidance.rho == pytest.approx(0.123), "the token holder's slider did not act"
    intruders = [p for p in studio.panels.clients.values() if not p.authorised]
    assert all("g_rho" not in p.controls for p in intruders)



def test_teleop_is_included_refuses_without_token_and_collect_mode_shows_its_arm() -> None:
    import importlib.util

    if importlib.util.find_spec("studio.teleop.ws") is None:
        pytest.skip("the teleop modules are not there yet")
    from starlette.websockets import WebSocketDisconnect

    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=True, policy_config=TINY, shipped=False,
               env_factory=default_env_factory(n_points=64, image_size=(64, 64)), scene_hz=20, quiet=True)
    try:
        assert s.teleop is not None and "/ws/teleop" in {getattr(r, "path", "") for r in s.api.routes}
        with TestClient(s.api) as client:
            with pytest.raises(WebSocketDisconnect):
                with client.websocket_connect("/ws/teleop") as ws:
                    ws.receive_json()
            with client.websocket_connect(f"/ws/teleop?token={TOKEN}") as ws:
                assert ws.receive_json()["type"] == "state"
        s.scene.set_mode("Collect")
        assert _wait(lambda: s.scene._teleop_frame is not None, 10)
        assert s.scene.teleop_nodes.frame_node.visible and not s.scene.sides[0].frame_node.visible
        assert "COLLECT" in s.scene.teleop_nodes.label.text
    finally:
        s.close()


def test_recording_plays_back_without_the_studio(studio, tmp_path) -> None:
    studio.scene.start_recording()
    n = studio.scene.updates
    assert _wait(lambda: studio.scene.updates > n + 5, 20)
    viser_file, html_file = studio.scene.stop_recording(tmp_path)
    assert viser_file.suffix == ".viser" and viser_file.stat().st_size > 10_000  # meshes and clouds inside
    html = html_file.read_text()
    assert "__VISER_EMBED_DATA__" in html and len(html) > viser_file.stat().st_size


def test_scene_edits_reach_both_sides_and_a_new_checkpoint_loads_without_restart(studio, tmp_path) -> None:
    from policy import save_checkpoint

    state = studio.state
    name = state.add_obstacle("mug")
    envs = state.loop.envs
    assert all(name in env.objects and env.objects[name].role == "obstacle" for env in envs)
    pos = envs[0].object_position(name)
    assert abs(envs[1].object_position(name) - pos).max() < 1e-6
    state.move_object(name, pos + [0.0, 0.05, 0.0])
    assert abs(envs[1].object_position(name)[1] - (pos[1] + 0.05)) < 1e-6
    distractor = state.add_distractor()
    assert all(env.objects[distractor].role == "distractor" for env in envs)
    state.set_camera("shifted" if "shifted" in __import__("sim").VIEWS else "front")
    with pytest.raises(ValueError, match="unknown obstacle"):
        state.add_obstacle("dragon")
    save_checkpoint(state.loop.model, tmp_path / "ckpt")
    state.load_checkpoint(tmp_path / "ckpt")
    assert not state.source.untrained and state.loop.control_step == 0
    state.step_once()
    assert state.loop.n_inferences == 1


def test_with_no_viewer_the_scene_sends_nothing_and_a_viewer_that_connects_sees_the_robot_move(studio) -> None:
    """The scene thread built and sent every update with no page open: on the command line's
    `--no-page` benchmark that made each inference 2-3x slower."""
    studio.runner.pause()
    assert _wait(lambda: not studio.server.get_clients(), 10)
    skipped = studio.scene.skipped
    assert _wait(lambda: studio.scene.skipped > skipped, 10)  # an update under way when the last client left is done
    n, skipped = studio.scene.updates, studio.scene.skipped
    assert _wait(lambda: studio.scene.skipped > skipped + 10, 20)
    assert studio.scene.updates == n, "scene updates were pushed with no viewer connected"
    sent = []
    robot = studio.scene.sides[0].robot
    original = robot.update_cfg
    robot.update_cfg = lambda cfg: (sent.append(cfg), original(cfg))
    try:
        seq = studio.state.frame.seq
        studio.runner.single_step()  # moves the robot while nobody watches
        assert _wait(lambda: studio.state.frame.seq > seq, 30)  # the step's frame is published
        q = studio.state.frame.sides[0].joints
        assert studio.scene.updates == n and not sent
        with viewer(studio.viser_port) as v:
            assert _wait(lambda: studio.scene.updates > n, 20), "no scene update with a viewer connected"
            got = v.messages  # viser's stored scene has come; what follows are updates
            assert _wait(lambda: v.messages > got, 20), "the connected viewer received no update"
            assert _wait(lambda: sent and np.abs(sent[-1][:7] - q[:7]).max() < 1e-5, 20), \
                "the viewer was not brought to the robot's pose"
        assert _wait(lambda: not studio.server.get_clients(), 10)
        n, skipped = studio.scene.updates, studio.scene.skipped
        assert _wait(lambda: studio.scene.skipped > skipped + 10, 20)
        assert studio.scene.updates <= n + 1, "updates went on after the viewer left"
    finally:
        del robot.update_cfg


def test_a_paused_studio_stops_sending_robot_poses_and_a_step_sends_them(studio) -> None:
    """An idle studio re-sent both robots' unchanged poses 30 times a second (~20% of a core)."""
    studio.runner.pause()
    sent = []
    robots = [nodes.robot for nodes in studio.scene.sides]
    originals = [r.update_cfg for r in robots]
    for i, r in enumerate(robots):
        r.update_cfg = lambda cfg, i=i: (sent.append(i), originals[i](cfg))
    with viewer(studio.viser_port):
        try:
            def quiet() -> bool:  # ten scene updates without a robot pose sent
                sent.clear()
                n = studio.scene.updates
                assert _wait(lambda: studio.scene.updates > n + 10, 20)
                return not sent

            # the step in progress and the view's interpolation toward it finish, then nothing is sent
            assert _wait(quiet, 60), f"{len(sent)} unchanged robot poses re-sent in ten updates while paused"
            studio.runner.single_step()  # the Step button
            assert _wait(lambda: set(sent) == {0, 1}, 30), "a control step moved no robot in the view"
        finally:
            for r in robots:
                del r.update_cfg


def test_uvicorn_access_log_never_prints_the_token(studio, capfd) -> None:
    import httpx

    if studio._http is None:
        studio.start_background()
    r = httpx.get(f"{studio.api_url}/api/health?token={TOKEN}&x=1")
    assert r.status_code == 200
    time.sleep(0.5)
    out, err = capfd.readouterr()
    assert "/api/health?token=REDACTED&x=1" in out + err, "the access log line is missing"
    assert TOKEN not in out + err


def test_state_reads_never_wait_for_the_sampler(http, studio) -> None:
    """Reads come from the document published after the last step: while the state's lock is
    held (as it is for a whole inference), GET /api/rollouts/state and /api/health answer."""
    import threading

    held, release = threading.Event(), threading.Event()

    def inference() -> None:
        with studio.state.lock:
            held.set()
            release.wait(30)

    sampler = threading.Thread(target=inference)
    sampler.start()
    try:
        assert held.wait(10)
        answers: list[int] = []
        reader = threading.Thread(target=lambda: answers.extend(
            [http.get("/api/rollouts/state").status_code, http.get("/api/health").status_code]))
        reader.start()
        reader.join(20)
        assert answers == [200, 200], "a read waited for the lock the sampler holds"
    finally:
        release.set()
        sampler.join()


def test_state_changing_calls_check_the_token_first_and_only_in_the_header(http) -> None:
    # Without a token, a malformed body is refused for the token (401), not validated (422).
    r = http.put("/api/guidance", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 401 and "control token" in r.json()["detail"]
    # ?token= opens the WebSocket only; on plain HTTP it would end up in URLs and history.
    assert http.post(f"/api/rollouts?token={TOKEN}", json={"action": "pause"}).status_code == 401
    assert http.post("/api/rollouts", json={"action": "pause"}, headers=AUTH).status_code == 200


def test_wrong_tokens_are_rate_limited_per_client(studio) -> None:
    from studio.web.api import create_api

    with TestClient(create_api(studio)) as client:  # a fresh limiter
        codes = [client.post("/api/rollouts", json={"action": "pause"},
                             headers={"Authorization": f"Bearer guess-{i}"}).status_code for i in range(14)]
    assert codes[:10] == [403] * 10 and set(codes[10:]) == {429}, codes


def test_a_request_without_a_token_is_401_and_not_counted_as_a_guess(studio) -> None:
    """schemathesis (tools/fuzz_api.py): a call without credentials answered 403, and a crowd of
    viewers without the token would have locked the controller's address out."""
    from studio.web.api import create_api

    with TestClient(create_api(studio)) as client:  # a fresh limiter
        codes = [client.post("/api/rollouts", json={"action": "pause"}).status_code for _ in range(14)]
        assert codes == [401] * 14, codes
        assert client.post("/api/rollouts", json={"action": "pause"}, headers=AUTH).status_code == 200


def test_a_method_the_path_does_not_take_is_405_with_or_without_the_token(http) -> None:
    """schemathesis: PUT /api/health answered 403 (the token check ran before the router)."""
    for path in ("/api/health", "/api/tasks", "/api/rollouts/state", "/api/demos"):
        for headers in ({}, AUTH):
            r = http.put(path, json={}, headers=headers)
            assert r.status_code == 405 and r.headers["allow"] == "GET", (path, headers, r.status_code)
    r = http.get("/api/rollouts")
    assert r.status_code == 405 and r.headers["allow"] == "POST"


def test_the_token_value_is_redacted_wherever_it_appears() -> None:
    record = logging.LogRecord("uvicorn.access", logging.INFO, "", 0, '%s - "%s %s HTTP/%s" %d', (
        "127.0.0.1:1", "GET", "/api/health?t=s3cret-value&x=1", "1.1", 200), None)
    RedactTokens("s3cret-value").filter(record)
    assert "s3cret-value" not in record.getMessage() and "t=REDACTED&x=1" in record.getMessage()


def test_a_weak_token_is_refused_off_localhost(monkeypatch) -> None:
    import subprocess
    import sys

    env = {**__import__("os").environ, "LAN_O3DP_TOKEN": "x"}
    out = subprocess.run([sys.executable, "-m", "studio", "studio", "--host", "0.0.0.0"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "at least 16" in out.stdout + out.stderr, (out.stdout, out.stderr[-500:])


def test_viser_refuses_a_viewers_oversized_frame(studio) -> None:
    """viser accepts 50 MB frames; the studio bounds them (studio.web.app.MAX_CLIENT_FRAME)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from studio.web.app import MAX_CLIENT_FRAME

    with connect(f"ws://127.0.0.1:{studio.viser_port}", subprotocols=["viser-v1.1.1"], max_size=None) as ws:
        ws.send(b"x" * (MAX_CLIENT_FRAME + 1))
        with pytest.raises(ConnectionClosed) as closed:
            for _ in range(1000):
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009  # message too big
    assert studio.server.get_port() == studio.viser_port  # the server itself serves on


def test_guidance_types_are_strict_and_bounds_are_in_the_schema(http) -> None:
    for body in ({"last_step": 0}, {"xy_only": "yes"}, {"steps": 4.5}, {"window": 0}):
        r = http.put("/api/guidance", json=body, headers=AUTH)
        assert r.status_code == 422, (body, r.status_code, r.text)
    assert http.post("/api/rollouts", json={"action": "reset", "seed": False}, headers=AUTH).status_code == 422
    assert http.put("/api/guidance", json={"rho": 0}, headers=AUTH).status_code == 200  # an integer is a number
    window = http.get("/openapi.json").json()["components"]["schemas"]["Guidance"]["properties"]["window"]
    assert "minimum" in str(window) or "exclusiveMinimum" in str(window), window


def test_every_guidance_bound_is_in_openapi_and_its_edges_are_taken(http) -> None:
    """schemathesis: values the documented schema allowed were refused (`execute: 0`, `margin: 1`)
    because GuidanceParams checked bounds OpenAPI did not state. Each field's documented edge is
    taken, and the value just past it refused."""
    props = http.get("/openapi.json").json()["components"]["schemas"]["Guidance"]["properties"]

    def schema(name: str) -> dict:
        p = props[name]
        return next((a for a in p.get("anyOf", []) if a.get("type") != "null"), p)

    cases = []
    from policy.config import guidance_field_specs

    numeric = [n for n, m in guidance_field_specs().items() if m["kind"] in ("number", "integer")]
    assert {"rho", "q_star", "steps", "clip", "window", "margin", "smooth", "execute"} <= set(numeric)
    for name in numeric:  # every bounded field of the one schema, however many it grows
        s = schema(name)
        assert {"minimum", "exclusiveMinimum"} & set(s), (name, s)
        integer = s["type"] == "integer"
        step = 1 if integer else 1e-3
        if "minimum" in s:
            cases += [(name, s["minimum"], 200), (name, s["minimum"] - step, 422)]
        else:
            cases += [(name, s["exclusiveMinimum"] + step, 200), (name, s["exclusiveMinimum"], 422)]
        if "maximum" in s:
            cases += [(name, s["maximum"], 200), (name, s["maximum"] + step, 422)]
    before = http.get("/api/guidance").json()
    try:
        for name, value, code in cases:
            value = int(value) if schema(name)["type"] == "integer" else value
            r = http.put("/api/guidance", json={name: value}, headers=AUTH)
            assert r.status_code == code, (name, value, r.status_code, r.text)
            if code == 422:
                assert set(r.json()) == {"detail", "errors"} and name in r.json()["detail"]
            http.put("/api/guidance", json={k: before[k] for k in (name,)}, headers=AUTH)
    finally:
        http.put("/api/guidance", json=before, headers=AUTH)


def test_integers_take_integral_floats_and_every_bound_is_a_json_schema_keyword(http) -> None:
    """schemathesis: `window: 60705.0` and `seed: 141.0` are JSON Schema integers and were refused;
    a bound on a validated integer came out as pydantic's `ge`/`le`, which OpenAPI readers ignore."""
    before = http.get("/api/guidance").json()
    try:
        r = http.put("/api/guidance", json={"window": 60705.0, "execute": 3.0}, headers=AUTH)
        assert r.status_code == 200 and r.json()["window"] == 60705 and r.json()["execute"] == 3, r.text
        for body in ({"window": 2.5}, {"execute": True}, {"steps": "4"}):
            assert http.put("/api/guidance", json=body, headers=AUTH).status_code == 422, body
    finally:
        http.put("/api/guidance", json=before, headers=AUTH)
    r = http.post("/api/rollouts", json={"action": "reset", "seed": 141.0}, headers=AUTH)
    assert r.status_code == 200 and r.json()["seed"] == 141
    spec = http.get("/openapi.json").text
    assert '"ge"' not in spec and '"le"' not in spec and '"gt"' not in spec, "a bound OpenAPI does not read"


def test_health_says_ready_once_every_skills_scene_is_built(http) -> None:
    """The first instruction took 1.6-1.8 s (every skill's scene built, the parser's model loaded):
    the studio builds them at start and says so in /api/health."""
    from studio.skills import SKILLS
    from studio.web import state as state_module

    assert _wait(lambda: http.get("/api/health").json()["ready"], 120), "the warm-up never finished"
    assert {s.task for s in SKILLS.values()} <= set(state_module._SCENE_OBJECTS)


def test_a_405_names_every_method_of_the_path(http) -> None:
    r = http.delete("/api/guidance", headers=AUTH)
    assert r.status_code == 405 and set(r.headers["allow"].split(", ")) >= {"GET", "PUT"}, r.headers
    assert "PUT" in r.json()["detail"]
    assert http.get("/api/no-such-route").status_code == 404  # other errors keep FastAPI's JSON


def test_the_data_folder_is_never_the_current_folder(tmp_path, monkeypatch) -> None:
    from studio.data_dir import data_dir

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("LAN_O3DP_DATA", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert data_dir() == (tmp_path / "xdg" / "lan-o3dp").resolve()
    monkeypatch.setenv("LAN_O3DP_DATA", str(tmp_path / "env"))
    assert data_dir() == (tmp_path / "env").resolve()
    assert data_dir(tmp_path / "flag") == (tmp_path / "flag").resolve()


def test_a_studio_started_in_any_folder_writes_nothing_there(tmp_path, monkeypatch) -> None:
    cwd, data = tmp_path / "cwd", tmp_path / "data"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    s = Studio("pour", port=free_port(), api_port=free_port(), token=TOKEN, teleop=True, policy_config=TINY, shipped=False,
               env_factory=default_env_factory(n_points=64, image_size=(64, 64)), scene_hz=20, quiet=True, data=data)
    try:
        assert s.teleop is not None
        teleop = s.teleop
        teleop.record("start")
        assert _wait(lambda: len(teleop._recorder or []) >= 2, 30), "the teleop loop recorded nothing"
        assert teleop.record("save").status == "saved"
        s.scene.start_recording()
        time.sleep(0.3)
        s.scene.stop_recording(s.data / "recordings")
        assert (data / "demos" / "pour.zarr").is_dir(), "the teleop episode was not saved under the data folder"
        assert list((data / "recordings").glob("*.viser"))
        assert list(cwd.iterdir()) == [], f"the studio wrote into the folder it was started in: {list(cwd.iterdir())}"
    finally:
        s.close()


def test_a_failed_side_says_why() -> None:
    from studio.closed_loop import SideFigures
    from studio.web.scene import failure_reason

    assert failure_reason(SideFigures(done=True, step=160)) == "time limit (160 steps)"
    assert failure_reason(SideFigures(done=True, step=160, collisions=3)) == "time limit (160 steps), 3 steps in contact"
    assert failure_reason(SideFigures(done=True, step=40, reason="bowl left the table")) == "bowl left the table"


def test_openapi_documents_the_refusals_as_they_are_sent(http) -> None:
    spec = http.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["controlToken"]["scheme"].lower() == "bearer"
    schemas = spec["components"]["schemas"]
    for path, method in (("/api/guidance", "put"), ("/api/instruction", "post"), ("/api/rollouts", "post")):
        op = spec["paths"][path][method]
        assert {"controlToken": []} in op["security"], f"{method} {path} does not name the token"
        for code in ("400", "401", "403", "422", "429"):
            assert code in op["responses"], f"{method} {path} does not document {code}"
        ref = op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].rsplit("/", 1)[1]
        assert set(schemas[ref]["properties"]) == {"detail", "errors"}
    # what is sent matches what is documented
    refused = http.put("/api/guidance", json={"rho": 0.1})
    assert refused.status_code == 401 and set(refused.json()) == {"detail"}
    wrong = http.put("/api/guidance", json={"rho": 0.1}, headers={"Authorization": "Bearer not-it"})
    assert wrong.status_code == 403 and set(wrong.json()) == {"detail"}
    bad = http.put("/api/guidance", json={"rho": "far"}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert bad.status_code == 422 and set(bad.json()) == {"detail", "errors"}
    assert all(set(e) == {"loc", "msg"} for e in bad.json()["errors"])
    garbled = http.put("/api/guidance", content=b"\xff\xfe{", headers={"Authorization": f"Bearer {TOKEN}",
                                                                       "Content-Type": "application/json"})
    assert garbled.status_code in (400, 422) and "detail" in garbled.json()


def test_an_instruction_drives_the_scene(studio) -> None:
    state = studio.state
    state.set_task("pour")
    assert "kettle" not in state.loop.envs[0].objects
    plan = state.apply_plan("pour the bowl into the pan and keep away from the kettle")
    assert plan["skill"] == "pour" and "kettle" in plan["obstacles"]
    assert all(env.objects["kettle"].role == "obstacle" for env in state.loop.envs)
    assert any("added a kettle" in c for c in plan["changes"])
    # another task's skill: its scene is loaded
    plan = state.apply_plan("sweep the pan with the brush")
    assert plan["skill"] == "brush" and state.task == "brush"
    assert any("switched to the brush scene" in c for c in plan["changes"])
    state.set_task("pour")


def test_the_api_docs_load_without_a_network(http) -> None:
    page = http.get("/docs")
    assert page.status_code == 200 and "swagger-ui-bundle.js" in page.text
    assert "cdn." not in page.text and "https://" not in page.text, "the docs page fetches from the network"
    assert http.get("/docs-assets/swagger-ui-bundle.js").status_code == 200
    assert http.get("/docs-assets/swagger-ui.css").status_code == 200


def test_the_api_only_ever_narrows_the_guidance_schemas_bounds() -> None:
    from studio.web.api import _narrowed

    assert _narrowed({"ge": 0.0}, {"le": 10.0}) == {"ge": 0.0, "le": 10.0}
    assert _narrowed({"ge": 1, "le": 1000}, {"le": 100}) == {"ge": 1, "le": 100}
    assert _narrowed({"gt": 0.0, "le": 0.3}, {"le": 1.0}) == {"gt": 0.0, "le": 0.3}  # a looser API bound is ignored
