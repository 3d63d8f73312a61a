"""The studio's HTTP API (FastAPI): routes, pydantic models, the control token.

Routes (docs/design.md's contract): ``GET /api/health``, ``GET /api/tasks``, ``GET /api/policies``,
``GET|PUT /api/guidance``, ``POST /api/instruction``, ``POST /api/rollouts``,
``GET /api/rollouts/state``, ``GET /api/demos``; OpenAPI at ``/docs``. Static files: the
device page of ``web_assets/`` at ``/device/`` and viser's client bundle at ``/viser/``
(``/`` redirects to it with ``?websocket=`` pointing at the viser server), so one origin
holds the 3-D view and our own device JavaScript.

Control: any number of viewers, one controller. State-changing requests need the token
(``Authorization: Bearer <token>``, or ``?token=`` on a WebSocket); without it -> 401, with a
wrong one -> 403 (ten wrong ones in ten seconds -> 429).
Bad bodies (NaN, infinity, out-of-range rho or Q*, unknown mode) -> 422 with a message,
and the running rollout is not touched.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import secrets
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from fastapi import Depends, FastAPI, HTTPException, Request, Security
from fastapi.security import HTTPBearer
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, model_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

import web_assets
from policy import GuidanceParams
from studio.language import MAX_CHARS

WEB_ASSETS = Path(web_assets.__file__).resolve().parent  # the device page (package data of the distribution)
TOKEN_ENV = "LAN_O3DP_TOKEN"


# ----- models -----
def _integral(value: Any) -> Any:
    """JSON Schema's ``integer`` takes ``60705.0`` (a number with no fraction), and so does the
    API; booleans and fractions stay refused by the strict integer behind this."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _integer(**bounds: Any) -> Any:
    """A strict integer that also takes integral floats, with ``bounds`` stated in its JSON
    Schema (bounds given after the validator would come out as pydantic's own ``ge``/``le``
    keywords, which OpenAPI readers ignore)."""
    return Annotated[int, Field(**bounds), BeforeValidator(_integral)]


# What the API takes narrower than the guidance schema: a rho past 10 m or a Q* past 1 m is no
# guidance anyone can watch, and a 1000-step inference would hold the studio for minutes. The
# panel offers these ranges; every other bound is the schema's own (policy.config.guidance_field_specs).
# Only ever narrower: _narrowed keeps the tighter of the two bounds.
API_NARROWING: dict[str, dict[str, float]] = {"rho": {"le": 10.0}, "q_star": {"le": 1.0}, "steps": {"le": 100}}


def _narrowed(schema: dict[str, float], api: dict[str, float]) -> dict[str, float]:
    """The schema's bounds with the API's, the tighter of each kind (an API bound looser than
    the schema's would document values GuidanceParams refuses)."""
    out = dict(schema)
    for key, value in api.items():
        tighter = min if key in ("le", "lt") else max
        out[key] = tighter(out[key], value) if key in out else value
    return out


def _guidance_field_type(name: str, meta: Any) -> Any:
    """The pydantic type of one GuidanceParams field, from the schema's own checks: bounds land
    in OpenAPI (minimum, maximum, exclusiveMinimum), so a value the documented schema allows is
    one the studio takes."""
    kind = meta["kind"]
    if kind == "choice":
        return Literal[meta["choices"]]  # type: ignore[valid-type]
    if kind == "flag":
        return bool
    bounds = _narrowed(meta["bounds"], API_NARROWING.get(name, {}))
    inner = _integer(**bounds) if kind == "integer" else Annotated[float, Field(**bounds)]
    return Optional[inner] if meta["optional"] else inner


def _validate_through_schema(self: BaseModel) -> BaseModel:
    GuidanceParams.from_dict(self.model_dump())  # the one schema's own checks (ranges, types)
    return self


def _guidance_model() -> type[BaseModel]:
    """A pydantic model derived field by field from :class:`policy.GuidanceParams`."""
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(GuidanceParams):
        fields[f.name] = (_guidance_field_type(f.name, f.metadata), Field(f.default))
    return create_model(
        "Guidance",
        # strict: `seed: false` or `last_step: 0` is a type error, not a coerced value
        __config__=ConfigDict(extra="forbid", allow_inf_nan=False, strict=True),
        __validators__={"schema_checks": model_validator(mode="after")(_validate_through_schema)},
        **fields,
    )


Guidance = _guidance_model()
Guidance.__doc__ = "Guidance parameters (docs/design.md's schema, derived from policy.GuidanceParams)."


class Instruction(BaseModel):
    """An instruction to parse and run."""

    model_config = ConfigDict(extra="forbid", strict=True)
    text: str = Field(min_length=1, max_length=MAX_CHARS)


class RolloutCommand(BaseModel):
    """Start, stop (pause), single-step or reset the side-by-side rollout."""

    model_config = ConfigDict(extra="forbid", strict=True)
    action: Literal["start", "stop", "pause", "step", "reset"]
    seed: Optional[_integer(ge=0, le=2**31 - 1)] = None  # type: ignore[valid-type]


# ----- token -----
def make_token() -> str:
    """The control token: ``LAN_O3DP_TOKEN`` when set, otherwise a fresh random one."""
    import os

    return os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(18)


def token_matches(given: str | None, token: str) -> bool:
    """Constant-time comparison of a presented token with the studio's."""
    return bool(given) and secrets.compare_digest(str(given).encode(), token.encode())


MIN_NETWORK_TOKEN = 16  # characters a token must have when the studio listens beyond loopback


def weak_token_reason(token: str, host: str, localhosts: tuple[str, ...]) -> str | None:
    """Why ``token`` must not guard a studio bound to ``host`` (None when it may)."""
    if host in localhosts or len(token) >= MIN_NETWORK_TOKEN:
        return None
    return (f"the control token has {len(token)} characters; bound to {host} it must have at least "
            f"{MIN_NETWORK_TOKEN} (unset {TOKEN_ENV} for a generated one, or bind to 127.0.0.1)")


def _bearer(header: str) -> str:
    """The credentials of an ``Authorization: Bearer <credentials>`` header ('' when there are none)."""
    scheme, _, value = header.strip().partition(" ")
    return value.strip() if scheme.lower() == "bearer" else ""


def make_check_token(token: str):
    """``check_token(request_or_websocket_or_str) -> bool``: the Bearer header, ``?token=`` on a
    WebSocket handshake only (browsers cannot set its headers), or the token itself. Plain HTTP
    routes take the header alone, so the token stays out of URLs, logs and history."""

    def check_token(conn: Any) -> bool:
        if conn is None or isinstance(conn, str):
            return token_matches(conn, token)
        if token_matches(_bearer(conn.headers.get("authorization", "")), token):
            return True
        if conn.scope.get("type") == "websocket":
            return token_matches(conn.query_params.get("token"), token)
        return False

    return check_token


class FailureLimiter:
    """Wrong tokens per client address: after ``burst`` failures within ``window`` seconds the
    client is refused (429) until the window has passed, so guessing runs at a few tries a second."""

    def __init__(self, burst: int = 10, window: float = 10.0) -> None:
        import collections
        import threading
        import time

        self.burst, self.window, self._clock = burst, window, time.monotonic
        self._failures: dict[str, collections.deque] = collections.defaultdict(collections.deque)
        self._lock = threading.Lock()

    def _recent(self, client: str, now: float):
        q = self._failures[client]
        while q and now - q[0] > self.window:
            q.popleft()
        return q

    def blocked(self, client: str) -> bool:
        with self._lock:
            return len(self._recent(client, self._clock())) >= self.burst

    def failed(self, client: str) -> None:
        with self._lock:
            now = self._clock()
            self._recent(client, now).append(now)


class RedactTokens(logging.Filter):
    """Removes ``token=...`` and, when given, the token's value wherever it appears from log
    records (uvicorn's access log prints query strings: ``?t=TOKEN`` as well as ``?token=``)."""

    PATTERN = re.compile(r"(token=)[^&\s\"']+")

    def __init__(self, token: str | None = None) -> None:
        super().__init__()
        self.token = token

    def _clean(self, text: str) -> str:
        text = self.PATTERN.sub(r"\1REDACTED", text)
        return text.replace(self.token, "REDACTED") if self.token else text

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(self._clean(a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = self._clean(record.msg)
        return True


def install_log_redaction(token: str | None = None) -> None:
    """Attach :class:`RedactTokens` (for ``token``'s value too) to uvicorn's loggers and handlers."""
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn"):
        logger = logging.getLogger(name)
        for owner in (logger, *logger.handlers):
            for f in [f for f in owner.filters if isinstance(f, RedactTokens)]:
                owner.removeFilter(f)
            owner.addFilter(RedactTokens(token))


# ----- the refusals, as they are sent -----
class ErrorBody(BaseModel):
    """Every refusal: what was wrong and what would be right."""

    detail: str


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str


class ValidationErrorBody(BaseModel):
    """A request the schema refuses (422): one sentence, and each field's complaint."""

    detail: str
    errors: list[FieldError]


class Unprocessable(Exception):
    """A body the schema takes but the studio cannot carry out (an instruction it does not
    understand, a combination GuidanceParams refuses): 422 as :class:`ValidationErrorBody`."""

    def __init__(self, detail: str, loc: tuple[str | int, ...] = ("body",)) -> None:
        super().__init__(detail)
        self.detail, self.loc = detail, list(loc)


# The bearer scheme in OpenAPI (the check itself is the middleware's: before the body is read).
BEARER = HTTPBearer(auto_error=False, scheme_name="controlToken",
                    description="the control token printed at start-up: Authorization: Bearer <token>")
CONTROL_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "the body is not JSON"},
    401: {"model": ErrorBody, "description": "no control token (viewers may only read)",
          "headers": {"WWW-Authenticate": {"schema": {"type": "string"}, "description": "Bearer"}}},
    403: {"model": ErrorBody, "description": "a wrong control token"},
    422: {"model": ValidationErrorBody, "description": "the body does not fit the schema"},
    429: {"model": ErrorBody, "description": "too many wrong tokens from this client; wait",
          "headers": {"Retry-After": {"schema": {"type": "string"}, "description": "seconds to wait"}}},
}


# ----- the app -----
def _finite(x: Any) -> Any:
    return x if not isinstance(x, float) or math.isfinite(x) else None


def _local_docs(app: FastAPI) -> None:
    """``/docs``: Swagger UI from the swagger-ui-bundle package, not a CDN (FastAPI's default page
    loads its script from the network and stays blank on a machine without one)."""
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.staticfiles import StaticFiles
    from swagger_ui_bundle import swagger_ui_path

    app.mount("/docs-assets", StaticFiles(directory=swagger_ui_path), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url="/openapi.json", title="Lan-o3dp Studio API",
                                   swagger_js_url="/docs-assets/swagger-ui-bundle.js",
                                   swagger_css_url="/docs-assets/swagger-ui.css", swagger_favicon_url="")


def create_api(studio: Any) -> FastAPI:
    """The FastAPI app over a running :class:`studio.web.app.Studio` (state, runner, token)."""
    app = FastAPI(title="Lan-o3dp Studio", version="0.1.0", docs_url=None, redoc_url=None,
                  description="Language-guided object-centric diffusion policy: live guided vs unguided rollouts.")
    _local_docs(app)
    state = studio.state
    check_token = studio.check_token
    limiter = FailureLimiter()
    refusal = ("this call changes the studio: send the control token printed at start-up "
               "as 'Authorization: Bearer <token>'")

    def refuse(request: Request) -> JSONResponse | None:
        """None when ``request`` carries the token; else the refusal as it is sent: 401 (with
        ``WWW-Authenticate: Bearer``) when it presents no bearer token at all, 403 for a wrong
        one, 429 once a client has sent too many wrong ones. Only wrong tokens count as guesses."""
        client = request.client.host if request.client else "?"
        if limiter.blocked(client):
            return JSONResponse(status_code=429, headers={"Retry-After": f"{limiter.window:g}"}, content={
                "detail": f"too many wrong control tokens from {client}; wait {limiter.window:g} s"})
        if check_token(request):
            return None
        if not _bearer(request.headers.get("authorization", "")):
            return JSONResponse(status_code=401, headers={"WWW-Authenticate": "Bearer"}, content={"detail": refusal})
        limiter.failed(client)
        return JSONResponse(status_code=403, content={"detail": "wrong control token: " + refusal})

    def control(request: Request) -> None:
        """The routes' own check (the middleware has refused a request without the token already)."""
        if not check_token(request):
            raise HTTPException(403, refusal)

    controlled_routes: list[Any] = []  # filled at the first request, once every route exists

    def is_controlled(request: Request) -> bool:
        if not controlled_routes:
            controlled_routes.extend(r for r in app.routes if isinstance(r, APIRoute)
                                     and any(d.call is control for d in r.dependant.dependencies))
        path, method = request.url.path, request.method
        return any(method in r.methods and r.path_regex.match(path) for r in controlled_routes)

    @app.middleware("http")
    async def _token_first(request: Request, call_next: Any) -> Any:
        """State-changing calls are checked before their body is read or validated (a 401/403,
        not a 422, for a caller without the token), and wrong tokens are rate-limited. A method
        the path does not take is left to the router (405 with ``Allow``), token or not."""
        if is_controlled(request):
            answer = refuse(request)
            if answer is not None:
                return answer
        return await call_next(request)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        """FastAPI's own JSON errors, except that a 405 names every method the path takes: a
        path served by two routes (GET and PUT /api/guidance) said ``Allow: GET``."""
        if exc.status_code == 405:
            allowed = sorted({m for r in app.routes if getattr(r, "methods", None) and r.path_regex.match(request.url.path)
                              for m in r.methods})
            return JSONResponse(status_code=405, headers={"Allow": ", ".join(allowed)},
                                content={"detail": f"{request.method} is not served here; use {', '.join(allowed)}"})
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail},
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(Unprocessable)
    async def _unprocessable(request: Request, exc: Unprocessable) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": exc.detail,
                                                      "errors": [{"loc": exc.loc, "msg": exc.detail}]})

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", "")} for e in exc.errors()]
        detail = "; ".join(f"{'.'.join(str(x) for x in e['loc'][1:]) or 'body'}: {e['msg']}" for e in errors)
        return JSONResponse(status_code=422, content={"detail": f"invalid request: {detail}", "errors": errors})

    @app.get("/api/health")
    def health() -> dict[str, Any]:
        """``ready``: the start-up warm-up (instruction parser, every skill's scene) is done."""
        return {"status": "ok", "ready": studio.ready.is_set(), "task": state.task, "policy": state.source.label,
                "untrained": state.source.untrained, "backend": state.loop.backend,
                "backend_forward_ms": state.backend_timings,
                "side_processes": state.side_processes, "viser_port": studio.viser_port,
                "running": studio.runner.running, "error": studio.runner.error}

    @app.get("/api/tasks")
    def tasks() -> dict[str, Any]:
        from sim import task_names

        return {"tasks": list(task_names()), "current": state.task}

    @app.get("/api/policies")
    def policies() -> dict[str, Any]:
        from studio.skills import SKILLS

        return {"skills": [{"name": s.name, "task": s.task, "targets": list(s.targets), "description": s.description,
                            "checkpoint": None if s.checkpoint is None else str(s.checkpoint)} for s in SKILLS.values()],
                "running": state.source.label}

    @app.get("/api/guidance", response_model=Guidance)
    def get_guidance() -> dict[str, Any]:
        return state.guidance.to_dict()

    controlled = dict(dependencies=[Depends(control), Security(BEARER)], responses=CONTROL_RESPONSES)

    @app.put("/api/guidance", response_model=Guidance, **controlled)
    def put_guidance(body: Guidance) -> dict[str, Any]:  # type: ignore[valid-type]
        """Replace the guided side's guidance; fields left out keep their current values."""
        merged = {**state.guidance.to_dict(), **body.model_dump(exclude_unset=True)}
        try:
            params = GuidanceParams.from_dict(merged)
        except ValueError as exc:
            raise Unprocessable(str(exc)) from None
        state.set_guidance(params)
        return params.to_dict()

    @app.post("/api/instruction", **controlled)
    def instruction(body: Instruction) -> dict[str, Any]:
        from studio.language import ParseError

        try:
            plan = state.apply_plan(body.text)
        except ParseError as exc:
            raise Unprocessable(str(exc), ("body", "text")) from None
        return {**plan, "task": state.task, "instruction": body.text}

    @app.post("/api/rollouts", **controlled)
    def rollouts(body: RolloutCommand) -> dict[str, Any]:
        runner = studio.runner
        if body.action == "start":
            runner.start()
        elif body.action in ("stop", "pause"):
            runner.pause()
        elif body.action == "step":
            runner.single_step()
        elif body.action == "reset":
            runner.pause()
            state.reset(body.seed)
        return {"action": body.action, "running": runner.running, **state.snapshot()}

    @app.get("/api/rollouts/state")
    def rollout_state() -> dict[str, Any]:
        snap = state.snapshot()
        snap["running"] = studio.runner.running
        snap["real_time_factor"] = round(studio.runner.real_time_factor, 3)
        return snap

    @app.get("/api/demos")
    def demos() -> dict[str, Any]:
        return {"stores": list_demo_stores(studio.demos_root)}

    _static_routes(app, studio)
    return app


def list_demo_stores(root: Path) -> list[dict[str, Any]]:
    """Every ``*.zarr`` demonstration store under ``root`` with its episodes (or the error reading it)."""
    from demos.store import DemoStore, StoreError

    out: list[dict[str, Any]] = []
    if not root.is_dir():
        return out
    for path in sorted(root.rglob("*.zarr")):
        try:
            with DemoStore.open(path, "r") as store:
                out.append({"path": str(path), **store.info()})
        except (StoreError, OSError, ValueError) as exc:
            out.append({"path": str(path), "error": str(exc)})
    return out


def _static_routes(app: FastAPI, studio: Any) -> None:
    from fastapi.staticfiles import StaticFiles

    import viser

    bundle = Path(viser.__file__).parent / "client" / "build"

    @app.get("/", include_in_schema=False)
    def root(request: Request) -> RedirectResponse:
        host = request.url.hostname or "127.0.0.1"
        return RedirectResponse(f"/viser/?websocket=ws://{host}:{studio.viser_port}")

    @app.get("/viser/", include_in_schema=False)
    def viser_client() -> FileResponse:
        return FileResponse(bundle / "index.html")

    @app.get("/collect", include_in_schema=False)
    def collect(request: Request) -> HTMLResponse:
        """One page on one origin: the 3-D view (viser's client) beside the device page (keyboard, gamepad, WebHID)."""
        host = request.url.hostname or "127.0.0.1"
        view = f"/viser/?websocket=ws://{host}:{studio.viser_port}"
        return HTMLResponse(COLLECT_PAGE.replace("{VIEW}", view).replace("{DEVICE}", _device_page()))

    @app.get("/device/", include_in_schema=False)
    def device_index() -> RedirectResponse:
        return RedirectResponse(_device_page())

    app.mount("/viser", StaticFiles(directory=bundle), name="viser")
    if WEB_ASSETS.is_dir():
        app.mount("/device", StaticFiles(directory=WEB_ASSETS, html=True), name="device")


def _device_page() -> str:
    for name in ("index.html", "device.html"):
        if (WEB_ASSETS / name).is_file():
            return f"/device/{name}"
    return "/device/"


COLLECT_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Lan-o3dp Studio: collect</title>
<style>html,body{margin:0;height:100%;font-family:sans-serif}body{display:flex}
#view{flex:3;border:0;height:100%}#device{flex:1;min-width:320px;border:0;border-left:1px solid #ccc;height:100%}</style>
<script>
// /collect?token=T: the tab keeps the token for the device frame (same origin, same session
// storage) and the address bar, history and screenshots lose it: typed once, or not at all.
(function () {
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  if (token) {
    sessionStorage.setItem("lan-o3dp-token", token);
    params.delete("token");
    const rest = params.toString();
    history.replaceState(null, "", location.pathname + (rest ? "?" + rest : "") + location.hash);
  }
})();
</script>
</head><body>
<iframe id="view" src="{VIEW}" title="3-D view"></iframe>
<iframe id="device" src="{DEVICE}" title="teleop devices" allow="hid; gamepad"></iframe>
<script>
// Teleop keys pressed while the 3-D view has focus drive the arm, not viser's camera: caught
// in the view frame's capture phase (before viser's handlers) and handed to the device frame,
// whose own key map (LanTeleop.KEY_MAP / KEY_ACTIONS) decides what they do. Typing in the
// view's panel (the token box, a number) is left alone.
(function () {
  const view = document.getElementById("view"), device = document.getElementById("device");
  const typing = (t) => t && (/^(INPUT|TEXTAREA|SELECT)$/.test(t.tagName) || t.isContentEditable);
  function teleopKeys() {
    const api = device.contentWindow && device.contentWindow.LanTeleop;
    if (!api) return null;
    return new Set([...Object.keys(api.KEY_MAP), ...Object.keys(api.KEY_ACTIONS), "ShiftLeft", "ShiftRight"]);
  }
  function hook() {
    const win = view.contentWindow;
    const forward = (ev) => {
      const keys = teleopKeys();
      if (!keys || !keys.has(ev.code) || typing(ev.target)) return;
      ev.preventDefault();
      ev.stopImmediatePropagation();
      device.contentWindow.dispatchEvent(new device.contentWindow.KeyboardEvent(ev.type, {
        code: ev.code, key: ev.key, repeat: ev.repeat, shiftKey: ev.shiftKey }));
    };
    win.addEventListener("keydown", forward, true);
    win.addEventListener("keyup", forward, true);
    // a key released after the view lost focus must not keep the arm going
    win.addEventListener("blur", () => device.contentWindow.dispatchEvent(new Event("blur")));
  }
  view.addEventListener("load", hook);
})();
</script>
</body></html>
"""
