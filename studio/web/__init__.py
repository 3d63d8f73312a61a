"""The browser studio: one process serving a viser scene and a FastAPI app.

- :mod:`studio.web.state`: the shared state (policy, side-by-side closed loop, the runner thread
  that steps it, the published snapshot every reader gets without waiting on the sampler);
- :mod:`studio.web.scene`: what the 3-D view draws of both sides (robots, objects, clouds, plans,
  the denoising animation) and the ``.viser``/HTML recordings;
- :mod:`studio.web.panels`: per-client GUI panels (read-only for viewers, controls for the
  holder of the control token);
- :mod:`studio.web.api`: the HTTP and WebSocket routes, their schema derived from the guidance schema;
- :mod:`studio.web.app`: starts viser and FastAPI and ties them together.

Imports ``studio.closed_loop``, ``studio.teleop``, ``studio.language``, ``studio.skills`` and the
packages below ``studio``; nothing outside ``studio.web`` and ``studio.cli`` imports it.
"""
