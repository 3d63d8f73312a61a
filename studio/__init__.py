"""The application: what composes the simulator, the policy and the store for a user.

Rooms:

- :mod:`studio.cli`: the ``lan-o3dp`` command line, one module per command;
- :mod:`studio.web`: the browser studio (viser scene and panels, the FastAPI app, the shared state);
- :mod:`studio.teleop`: teleoperation (devices, messages, the controller, its WebSocket and panel);
- :mod:`studio.language`: instruction parsing and grounding (offline model, LLM backend);
- :mod:`studio.closed_loop`: the one closed loop (env -> clouds -> policy -> guided sample -> env)
  that the studio, evaluation and calibration run;
- :mod:`studio.evaluation`: success, avoidance and calibration reports over seeded episodes;
- :mod:`studio.scale`: those episodes as Ray tasks (``eval --engine ray``), on evaluation's scene runner;
- :mod:`studio.skills`: the skill registry (skill -> task -> checkpoint -> target categories).

May import ``sim``, ``policy`` and ``demos`` (nothing imports ``studio``). Inside it the rooms
import downward only: ``cli`` and ``web`` may use every other room, ``teleop`` uses the closed
loop's neighbours but not ``web`` or ``cli``; ``closed_loop``, ``evaluation``, ``skills`` and
``language`` use no room above them, and ``scale`` none but ``evaluation`` (checked by tests/test_layering.py).
"""
