"""The LLM backend against a real OpenAI-compatible server on a loopback port.

The server is ``http.server`` in a thread speaking ``POST /v1/chat/completions``; each test
scripts its replies and reads back the requests the backend sent.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Iterator

import pytest

from studio.language import LLMBackend, LLMConfig, ParseError, parse
from studio.language._parse import offline_parser

SCENE = [
    {"name": "bowl", "category": "bowl", "color": "blue", "position": [0.5, 0.12, 0.0]},
    {"name": "pan", "category": "pan", "color": "black", "position": [0.55, -0.15, 0.0]},
    {"name": "kettle", "category": "kettle", "color": "silver", "position": [0.65, 0.0, 0.0]},
]


class _QuietServer(ThreadingHTTPServer):
    def handle_error(self, request, client_address) -> None:
        pass  # the timeout test's client hangs up before the slow reply is written


class ChatServer:
    """A scripted chat-completions server: replies in order, the last one repeats."""

    def __init__(self, replies: list[str], delay: float = 0.0, status: int = 200) -> None:
        self.replies, self.delay, self.status = list(replies), delay, status
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (http.server's naming)
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append(body)
                outer.headers.append(dict(self.headers))
                if outer.delay:
                    time.sleep(outer.delay)
                if self.path != "/v1/chat/completions":
                    self.send_response(404)
                    self.end_headers()
                    return
                content = outer.replies[min(len(outer.requests) - 1, len(outer.replies) - 1)]
                payload = json.dumps({"id": "x", "object": "chat.completion", "model": body.get("model"),
                                      "choices": [{"index": 0, "finish_reason": "stop",
                                                   "message": {"role": "assistant", "content": content}}]}).encode()
                self.send_response(outer.status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, *args) -> None:
                pass

        self.httpd = _QuietServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def serve() -> Iterator:
    servers: list[ChatServer] = []

    def start(replies: list[str], **kw) -> ChatServer:
        servers.append(ChatServer(replies, **kw))
        return servers[-1]

    yield start
    for s in servers:
        s.close()


def backend(url: str, **kw) -> LLMBackend:
    return LLMBackend(LLMConfig(base_url=url, model="test-model", api_key="sk-test", **kw), fallback=offline_parser())


GOOD = '{"skill": "pour", "targets": ["pan", "bowl"], "obstacles": ["kettle"]}'


def test_valid_reply_becomes_an_llm_plan(serve) -> None:
    server = serve(["Sure! ```json\n" + GOOD + "\n```"])
    plan = backend(server.url).parse("tip the bowl into the skillet, avoid the teapot", SCENE)
    assert plan.to_dict() == {"skill": "pour", "targets": ["bowl", "pan"], "obstacles": ["kettle"],
                              "source": "llm", "warnings": []}
    request = server.requests[0]
    assert request["model"] == "test-model"
    prompt = "\n".join(m["content"] for m in request["messages"])
    assert "tip the bowl into the skillet" in prompt and '"kettle"' in prompt and "pour" in prompt
    assert server.headers[0]["Authorization"] == "Bearer sk-test"


def test_invalid_names_are_sent_back_then_fixed(serve) -> None:
    server = serve(['{"skill": "pour", "targets": ["bucket", "pan"], "obstacles": []}',
                    '{"skill": "pouring", "targets": ["bowl", "pan"], "obstacles": []}', GOOD])
    plan = backend(server.url).parse("pour the bowl into the pan, mind the kettle", SCENE)
    assert (plan.skill, plan.targets, plan.obstacles, plan.source) == ("pour", ("bowl", "pan"), ("kettle",), "llm")
    assert len(server.requests) == 3
    feedback = server.requests[1]["messages"][-1]["content"]
    assert "no object named 'bucket'" in feedback
    assert "no skill named 'pouring'" in server.requests[2]["messages"][-1]["content"]


def test_gives_up_after_two_retries_with_the_reason(serve) -> None:
    server = serve(['{"skill": "pour", "targets": ["moon"], "obstacles": []}'])
    with pytest.raises(ParseError, match="no valid plan in 3 tries.*no object named 'moon'"):
        backend(server.url).parse("pour the bowl into the pan", SCENE)
    assert len(server.requests) == 3


def test_targets_that_do_not_fit_the_skill_are_refused(serve) -> None:
    server = serve(['{"skill": "pour", "targets": ["kettle", "pan"], "obstacles": []}'])
    with pytest.raises(ParseError, match="kettle is a kettle"):
        backend(server.url, retries=0).parse("pour the kettle into the pan", SCENE)


def test_model_refusal_is_an_error(serve) -> None:
    server = serve(['{"error": "there is no moon here"}'])
    with pytest.raises(ParseError, match="no moon"):
        backend(server.url).parse("fly to the moon", SCENE)
    assert len(server.requests) == 1


def test_reply_with_code_is_not_executed(serve, tmp_path) -> None:
    marker = tmp_path / "ran"
    server = serve([f"__import__('pathlib').Path('{marker}').touch()", GOOD])
    plan = backend(server.url).parse("pour the bowl into the pan", SCENE)
    assert plan.source == "llm" and not marker.exists()


def test_unreachable_server_falls_back_to_offline_with_notice() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.perf_counter()
    plan = backend(f"http://127.0.0.1:{port}").parse("pour the bowl into the skillet", SCENE)
    assert time.perf_counter() - start < 20  # a refused connection, not a hang
    assert plan.source == "offline" and plan.targets == ("bowl", "pan")
    assert "could not be used" in plan.warnings[0] and str(port) in plan.warnings[0]


def test_slow_server_times_out_and_falls_back(serve) -> None:
    server = serve([GOOD], delay=2.0)
    plan = backend(server.url, timeout=0.3).parse("pour the bowl into the pan", SCENE)
    assert plan.source == "offline" and "ReadTimeout" in plan.warnings[0]


def test_http_error_falls_back(serve) -> None:
    server = serve([GOOD], status=500)
    plan = backend(server.url).parse("pour the bowl into the pan", SCENE)
    assert plan.source == "offline" and "HTTP 500" in plan.warnings[0]


def test_config_from_environment(monkeypatch, serve) -> None:
    server = serve([GOOD])
    monkeypatch.setenv("LAN_O3DP_LLM_BASE_URL", server.url.removesuffix("/v1"))
    monkeypatch.setenv("LAN_O3DP_LLM_MODEL", "env-model")
    monkeypatch.delenv("LAN_O3DP_LLM_API_KEY", raising=False)
    plan = parse("pour the bowl into the pan", SCENE, backend="llm")
    assert plan.source == "llm"
    assert server.requests[0]["model"] == "env-model" and "Authorization" not in server.headers[0]


def test_unconfigured_llm_falls_back(monkeypatch) -> None:
    monkeypatch.delenv("LAN_O3DP_LLM_BASE_URL", raising=False)
    plan = parse("pour the bowl into the pan", SCENE, backend="llm")
    assert plan.source == "offline" and "LAN_O3DP_LLM_BASE_URL" in plan.warnings[0]
