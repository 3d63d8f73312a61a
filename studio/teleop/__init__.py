"""Teleoperation of the simulated Panda: devices to twists to end-effector targets.

- :mod:`studio.teleop.messages`: the wire schema of ``/ws/teleop`` (docs/teleop.md);
- :mod:`studio.teleop.devices`: keyboard, gamepad and SpaceMouse readings as normalised twists;
- :mod:`studio.teleop.controller`: the controller (speed limits on the norm, the watchdog,
  recording to the demonstration store);
- :mod:`studio.teleop.ws`: the WebSocket route; :mod:`studio.teleop.panel`: the jog panel.

Imports ``sim``, ``demos`` and ``studio.closed_loop``'s neighbours, never ``studio.web`` or ``studio.cli``.
"""

