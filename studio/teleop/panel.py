"""Teleoperation in viser: a GUI panel (jog buttons, gripper, record / save / discard, the
episode counter and the live success check) and an end-effector gizmo.

viser has no authentication and applies any client's GUI update to a shared control, so the
studio creates these per token-holding client (``client.gui``, ``client.scene``); pass
``allowed`` as well and every callback checks the client again. Jog buttons use
``on_hold`` at 30 Hz, which keeps the controller's 70 ms watchdog fed while held and lets
it stop the arm when the button is released (or the browser tab dies). The gizmo uses
transform controls' ``on_update`` (phases start / update / end): a drag sets a pose goal
that the controller approaches at its speed limits; between drags the gizmo follows the
commanded target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from studio.teleop.controller import TeleopError

if TYPE_CHECKING:
    from studio.teleop.controller import TeleopController

Allowed = Callable[[Any], bool]  # viser ClientHandle (or None) -> may it drive?

# Jog buttons: label, linear, angular (normalised; scaled by the jog-speed slider).
JOGS: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...] = (
    ("+x forward", (1, 0, 0), (0, 0, 0)),
    ("-x back", (-1, 0, 0), (0, 0, 0)),
    ("+y left", (0, 1, 0), (0, 0, 0)),
    ("-y right", (0, -1, 0), (0, 0, 0)),
    ("+z up", (0, 0, 1), (0, 0, 0)),
    ("-z down", (0, 0, -1), (0, 0, 0)),
    ("roll +", (0, 0, 0), (1, 0, 0)),
    ("roll -", (0, 0, 0), (-1, 0, 0)),
    ("pitch +", (0, 0, 0), (0, 1, 0)),
    ("pitch -", (0, 0, 0), (0, -1, 0)),
    ("yaw +", (0, 0, 0), (0, 0, 1)),
    ("yaw -", (0, 0, 0), (0, 0, -1)),
)
JOG_HZ = 30.0
# viser's hold callbacks reach the server with gaps well past their 33 ms period (a browser's
# timers, the GIL): the jog holds each twist this long, not the WebSocket stream's 70 ms, so a
# held button drives steadily; a release stops the arm within this plus one control tick.
JOG_WATCHDOG_S = 0.15


def _notify(event: Any, exc: Exception) -> None:
    client = getattr(event, "client", None)
    if client is not None:
        try:
            client.add_notification(title="Teleoperation", body=str(exc), color="red", auto_close_seconds=5.0)
        except Exception:
            pass


def status_markdown(state: dict[str, Any]) -> str:
    """The panel's status text for one state message."""
    rec = f"**recording**, {state['steps']} steps" if state["recording"] else "not recording"
    lines = [
        f"**{state['task']}** (seed {state['seed']}): {state['instruction']}",
        f"Episodes: **{state['episodes']} / {state['target_episodes']}**; {rec}",
        f"Success: {'**yes**' if state['success'] else 'not yet'}; gripper "
        f"{'closed' if state['gripper_closed'] else 'open'} ({1000 * state['gripper']:.0f} mm)",
    ]
    if state.get("problem"):
        lines.append(f"_{state['problem']}_")
    return "  \n".join(lines)


def add_teleop_panel(gui: Any, controller: "TeleopController", *, allowed: Allowed | None = None,
                     owner: object = None) -> None:
    """Add the teleoperation folder to ``gui`` (a token-holding client's ``client.gui``).

    Args:
        gui: a viser GUI API.
        controller: the studio's teleop controller.
        allowed: checked on every callback with the event's client; False ignores the event.
        owner: tags the status listener (``controller.remove_listeners(owner)`` when the client leaves).
    """
    source = f"gui:{id(gui):x}"

    def permitted(event: Any) -> bool:
        return allowed is None or bool(allowed(event.client))

    def guarded(fn: Callable[[], Any]) -> Callable[[Any], None]:
        def callback(event: Any) -> None:
            if not permitted(event):
                return
            try:
                fn()
            except TeleopError as exc:
                _notify(event, exc)

        return callback

    with gui.add_folder("Teleoperation"):
        status = gui.add_markdown(status_markdown(controller.state_message()))
        speed = gui.add_slider("Jog speed", min=0.1, max=1.0, step=0.05, initial_value=0.5)
        for label, linear, angular in JOGS:
            button = gui.add_button(label)

            def jog(lin=linear, ang=angular) -> None:
                k = float(speed.value)
                controller.twist(np.multiply(lin, k), np.multiply(ang, k), source=source, watchdog_s=JOG_WATCHDOG_S)

            button.on_hold(guarded(jog), callback_hz=JOG_HZ)
        gui.add_button("Gripper open / close").on_click(guarded(lambda: controller.gripper("toggle", source=source)))
        gui.add_button("Record").on_click(guarded(lambda: controller.record("start")))
        gui.add_button("Save episode").on_click(guarded(lambda: controller.record("save")))
        gui.add_button("Discard episode").on_click(guarded(lambda: controller.record("discard")))
        gui.add_button("New scene").on_click(guarded(lambda: controller.reset()))

    shown = [status.content]

    def refresh(state: dict[str, Any]) -> None:
        text = status_markdown(state)
        if text != shown[0]:
            shown[0] = text
            status.content = text

    controller.add_listener(refresh, owner=owner)


def add_ee_gizmo(
    scene: Any,
    controller: "TeleopController",
    *,
    allowed: Allowed | None = None,
    name: str = "/teleop/ee_target",
    scale: float = 0.15,
    owner: object = None,
) -> Any:
    """Add transform controls on the end-effector target; dragging them drives the arm.

    ``owner`` tags the listener that makes the gizmo follow the target between drags
    (``controller.remove_listeners(owner)`` when the client leaves). Returns the
    transform-controls handle.
    """
    state = controller.state_message()
    x, y, z, w = state["ee_quaternion"]
    gizmo = scene.add_transform_controls(
        name, scale=scale, position=tuple(state["ee_target"]), wxyz=(w, x, y, z), depth_test=False
    )
    dragging = [False]

    @gizmo.on_update
    def _(event: Any) -> None:
        if allowed is not None and not allowed(event.client):
            return
        dragging[0] = event.phase != "end"
        qw, qx, qy, qz = gizmo.wxyz
        try:
            controller.set_goal(gizmo.position, (qx, qy, qz, qw), source=f"gizmo:{event.client_id}")
        except TeleopError as exc:
            _notify(event, exc)

    def follow(state: dict[str, Any]) -> None:
        if dragging[0]:
            return
        target = np.asarray(state["ee_target"])
        if np.linalg.norm(target - np.asarray(gizmo.position)) > 1e-3:
            gizmo.position = tuple(target)
        qx, qy, qz, qw = state["ee_quaternion"]
        if np.abs(np.dot(np.asarray(gizmo.wxyz), (qw, qx, qy, qz))) < 0.99999:
            gizmo.wxyz = (qw, qx, qy, qz)

    controller.add_listener(follow, owner=owner)
    return gizmo
