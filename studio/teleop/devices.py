"""Server-side teleoperation devices behind one small interface (connect / read / disconnect).

Browser devices (keyboard, gamepad, WebHID SpaceMouse) live in ``web_assets/device.js`` and
speak the WebSocket schema; this module is for hardware on the studio machine's own USB. The
one implementation is :class:`SpaceMouse`, through the optional ``pyspacemouse`` package
(not a dependency: ``pip install pyspacemouse`` and the system's hidapi). :func:`pump`
streams a device into a :class:`~studio.teleop.TeleopController` on a thread.

Axis mapping (world frame of docs/design.md, operator seated behind the robot base looking
along +x): pushing the cap away is +x, left is +y, lifting is +z. pyspacemouse reports x to
the right, y away from the user and z up (its device specs already flip the raw HID signs),
so ``linear = (y, -x, z)`` and ``angular = (roll, pitch, -yaw)``. Button 0 held = rotation
only, otherwise translation only (diffusion_policy's default locks rotation); button 1
toggles the gripper.
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from studio.teleop.controller import TeleopController


@dataclass(frozen=True)
class DeviceReading:
    """One sample of a device: normalised twist in [-1, 1] and the held buttons."""

    linear: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular: tuple[float, float, float] = (0.0, 0.0, 0.0)
    buttons: tuple[bool, ...] = field(default_factory=tuple)


class TeleopDevice(Protocol):
    """A teleoperation device: ``connect``, then ``read`` as often as wanted, ``disconnect``."""

    name: str

    def connect(self) -> None: ...

    def read(self) -> DeviceReading: ...

    def disconnect(self) -> None: ...

    def __enter__(self) -> "TeleopDevice": ...

    def __exit__(self, *exc: object) -> None: ...


class DeviceUnavailable(RuntimeError):
    """The device's driver package is not installed or no device is connected."""


def _clip(v: float) -> float:
    return max(-1.0, min(1.0, float(v)))


class SpaceMouse:
    """A 3Dconnexion SpaceMouse on the server's USB, read through ``pyspacemouse``."""

    name = "spacemouse"

    def __init__(self, *, device: str | None = None) -> None:
        self._device_name = device
        self._module: Any = None
        self._handle: Any = None

    @staticmethod
    def available() -> bool:
        """True when ``pyspacemouse`` imports (a device may still be absent)."""
        try:
            importlib.import_module("pyspacemouse")
        except Exception:
            return False
        return True

    def connect(self) -> None:
        """Open the first SpaceMouse (or the named one).

        Raises:
            DeviceUnavailable: ``pyspacemouse`` is missing or finds no device.
        """
        try:
            self._module = importlib.import_module("pyspacemouse")
        except Exception as exc:
            raise DeviceUnavailable(
                f"the server-side SpaceMouse needs the optional package pyspacemouse ({exc}); "
                "install it with `pip install pyspacemouse`, or use the browser's WebHID device page"
            ) from None
        try:
            handle = self._module.open(device=self._device_name) if self._device_name else self._module.open()
        except Exception as exc:  # hidapi errors vary by platform
            raise DeviceUnavailable(f"pyspacemouse could not open a SpaceMouse: {exc}") from None
        if not handle:
            raise DeviceUnavailable("no SpaceMouse found on this machine's USB (pyspacemouse.open() found none)")
        self._handle = handle

    def read(self) -> DeviceReading:
        """The current twist and buttons, mapped to the world frame (see the module doc)."""
        if self._handle is None:
            raise RuntimeError("SpaceMouse.read() before connect()")
        s = self._module.read()
        buttons = tuple(bool(b) for b in getattr(s, "buttons", ()) or ())
        linear = (_clip(s.y), _clip(-s.x), _clip(s.z))
        angular = (_clip(s.roll), _clip(s.pitch), _clip(-s.yaw))
        if buttons[:1] == (True,):
            linear = (0.0, 0.0, 0.0)  # button 0 held: rotation only
        else:
            angular = (0.0, 0.0, 0.0)
        return DeviceReading(linear, angular, buttons)

    def disconnect(self) -> None:
        """Close the device (idempotent)."""
        if self._handle is not None:
            try:
                self._module.close()
            finally:
                self._handle = None

    def __enter__(self) -> "SpaceMouse":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


class DevicePump:
    """Reads a device at ``hz`` on a thread and feeds the controller twists and the gripper.

    Button 1's press toggles the gripper (an edge, not a level). Stop with :meth:`stop`;
    the controller's watchdog halts the arm if the pump dies.
    """

    def __init__(self, device: TeleopDevice, controller: "TeleopController", *, hz: float = 50.0) -> None:
        if hz <= 0:
            raise ValueError(f"hz must be positive, got {hz=}")
        self.device, self.controller, self.hz = device, controller, hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"teleop-{device.name}", daemon=True)
        self.error: str | None = None

    def start(self) -> "DevicePump":
        self._thread.start()
        return self

    def _run(self) -> None:
        source = f"device:{self.device.name}"
        was_pressed = False
        try:
            while not self._stop.is_set():
                r = self.device.read()
                self.controller.handle_message(
                    {"type": "twist", "linear": list(r.linear), "angular": list(r.angular)}, source=source
                )
                pressed = len(r.buttons) > 1 and r.buttons[1]
                if pressed and not was_pressed:
                    self.controller.handle_message({"type": "gripper", "command": "toggle"}, source=source)
                was_pressed = pressed
                time.sleep(1.0 / self.hz)
        except Exception as exc:  # a device unplugged mid-session: stop, say why
            self.error = f"{self.device.name} stopped: {exc}"

    def stop(self) -> None:
        """Stop reading and disconnect the device."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.device.disconnect()


def start_spacemouse(controller: "TeleopController", *, hz: float = 50.0) -> DevicePump | None:
    """Connect a server-side SpaceMouse and stream it into ``controller``; None when absent."""
    if not SpaceMouse.available():
        return None
    mouse = SpaceMouse()
    try:
        mouse.connect()
    except DeviceUnavailable:
        return None
    return DevicePump(mouse, controller, hz=hz).start()
