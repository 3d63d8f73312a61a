"""Per-client GUI panels (viser): what every viewer sees, and the controls only token holders get.

viser has no authentication and applies a client's GUI update to any control of the GUI
it was created in, disabled or not. So every viewer gets read-only panels (status, the
two sides' figures, plots) and a token box; state-changing controls are created in
``client.gui`` only after that client entered the control token, and every callback checks
again that the event's client is that authorised client.

Controls: rollout (task, seed, start / pause / step / reset, speed), instruction (parse ->
plan -> run), guidance (every field of the schema, effective at the next inference), scene
(obstacles by category or mesh file with a gizmo, camera view, clouds, A_0|k, denoising
scrubber), training from the collected demonstrations, and recording to ``.viser``/HTML.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

import numpy as np

from policy import GuidanceParams
from studio.closed_loop import collisions_text
from studio.web import guidance_panel
from studio.web.training import TrainingJob
from studio.web.state import OBSTACLE_CATEGORIES, SIDE_LABELS, SPEEDS



def _scales(data: tuple) -> dict[str, Any]:
    """uPlot scales for ``(x, *series)``: the y range padded so that a flat or near-flat curve
    still spans distinct tick labels (rounded, so that a plot is not re-sent every refresh)."""
    ys = np.concatenate([np.asarray(y, float).ravel() for y in data[1:]]) if len(data) > 1 else np.zeros(1)
    ys = ys[np.isfinite(ys)]
    lo, hi = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
    pad = max(0.05 * (hi - lo), 0.01 * max(abs(lo), abs(hi)), 0.005)
    return {"x": {"time": False}, "y": {"auto": False, "range": (round(lo - pad, 4), round(hi + pad, 4))}}


def _compare_name(params: GuidanceParams) -> str:
    return "unguided" if params.mode == "none" else params.mode


class _ClientPanel:
    """The panels of one connected client."""

    def __init__(self, owner: "Panels", client: Any) -> None:
        self.owner, self.client = owner, client
        self.authorised = False
        self.controls: dict[str, Any] = {}
        self.guidance: dict[str, Any] = {}  # schema field -> its control (studio.web.guidance_panel)
        self.ee_gizmo: Any = None  # the teleop target's transform controls (token holders, Collect mode)
        self.listener_owner = f"viser-client:{client.client_id}"  # tags its teleop listeners
        gui = client.gui
        gui.configure_theme(control_width="large", show_logo=False, dark_mode=False, show_share_button=False)
        self.header = gui.add_markdown(owner.header_text())
        self.status = gui.add_markdown("starting...")
        with gui.add_folder("Control", expand_by_default=True) as folder:
            self.control_folder = folder
            self.token_box = gui.add_text("Control token", "", hint="the token printed at start-up; viewers without it can only watch")
            self.unlock = gui.add_button("Unlock controls")
        # last in the panel, also after the controls an unlock adds: Guidance stays in view at 1280x800
        with gui.add_folder("Plots", expand_by_default=True, order=1000.0):
            self.cost_plot = self._plot("cost D over denoising steps (last inference)", "denoising step")
            self.clear_plot = self._plot("clearance over time (m)", "control step")
        self.unlock.on_click(self._on_unlock)

    def _plot(self, title: str, xlabel: str) -> Any:
        import viser.uplot as uplot

        x = np.zeros(1)
        return self.client.gui.add_uplot(
            (x, x.copy(), x.copy()),
            (uplot.Series(label=xlabel), uplot.Series(label=SIDE_LABELS[0], stroke="#1e78ff", width=2),
             uplot.Series(label=SIDE_LABELS[1], stroke="#ff8c00", width=2)),
            title=title, aspect=2.2, scales={"x": {"time": False}})

    # ----- authorisation -----
    def _on_unlock(self, event: Any) -> None:
        if event.client is None or event.client.client_id != self.client.client_id:
            return
        if self.authorised:
            return
        if not self.owner.studio.check_token(self.token_box.value.strip()):
            self.client.add_notification("Wrong token", "Controls stay locked; the token is printed where the studio was started.",
                                         color="red", auto_close_seconds=4.0)
            return
        self.token_box.remove()
        self.unlock.remove()
        self.build_controls()
        self.authorised = True
        self.client.add_notification("Controls unlocked", "You now control this studio.", color="green",
                                     auto_close_seconds=3.0)

    def guard(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """Wrap a callback: run only for this client, once authorised; errors become notifications."""

        def wrapped(event: Any) -> None:
            client = getattr(event, "client", None)
            if client is None or client.client_id != self.client.client_id or not self.authorised:
                return
            try:
                fn(event)
            except Exception as exc:  # a notification, never a traceback
                self.client.add_notification("Not done", f"{exc}", color="red", auto_close_seconds=6.0)

        return wrapped

    # ----- the controls -----
    def build_controls(self) -> None:
        """Create the state-changing controls in this client's GUI (token holders only)."""
        gui, studio = self.client.gui, self.owner.studio
        state, runner, c = studio.state, studio.runner, self.controls
        with self.control_folder:
            import sim

            c["task"] = gui.add_dropdown("Task", list(sim.task_names()), initial_value=state.task)
            c["seed"] = gui.add_number("Seed", state.seed, min=0, max=2**31 - 1, step=1)
            c["run"] = gui.add_button_group("Rollout", ("Start", "Pause", "Step", "Reset"))
            c["speed"] = gui.add_dropdown("Speed", list(SPEEDS), initial_value="real time")
            c["mode"] = gui.add_dropdown("Mode", ("Deploy", "Collect"), initial_value=state.mode,
                                         hint="Collect: teleoperate and record demonstrations")
        c["task"].on_update(self.guard(lambda e: self._on_task(c["task"].value)))
        c["run"].on_click(self.guard(self._on_run))
        c["speed"].on_update(self.guard(lambda e: setattr(runner, "speed", SPEEDS[c["speed"].value])))
        c["mode"].on_update(self.guard(self._on_mode))

        with gui.add_folder("Instruction", expand_by_default=True):
            c["text"] = gui.add_text("Instruction", state.instruction or "pour the bowl into the pan, keep away from the box",
                                     multiline=True)  # a sentence wraps instead of scrolling out of sight
            c["go"] = gui.add_button("Parse and run")
            c["plan"] = gui.add_markdown(self.owner.plan_text())
        c["go"].on_click(self.guard(self._on_instruction))

        self._guidance_controls()
        self._scene_controls()
        self._train_and_record()
        teleop = studio.teleop
        if teleop is not None:
            try:
                from studio.teleop.panel import add_ee_gizmo, add_teleop_panel
            except ImportError:
                return

            def allowed(client: Any) -> bool:
                return client is not None and client.client_id == self.client.client_id and self.authorised

            add_teleop_panel(gui, teleop, allowed=allowed, owner=self.listener_owner)
            # In this client's scene only (a viewer never gets it), over the teleop simulation,
            # shown while collecting (refresh keeps it in step with the mode).
            self.ee_gizmo = add_ee_gizmo(self.client.scene, teleop, allowed=allowed, owner=self.listener_owner)
            self.ee_gizmo.visible = state.mode == "Collect"

    def _guidance_controls(self) -> None:
        gui, c = self.client.gui, self.controls
        state = self.owner.studio.state
        with gui.add_folder("Guidance (next inference)", expand_by_default=True):
            self.guidance = guidance_panel.build(gui, state.guidance)
            c.update({f"g_{name}": handle for name, handle in self.guidance.items()})
            c["g_compare"] = gui.add_dropdown("right side", ("unguided", "noisy", "clean", "project"),
                                              initial_value=_compare_name(state.loop.sides[1].guidance),
                                              hint="what the comparison side runs (same settings otherwise)")
        for key in [k for k in c if k.startswith("g_")]:
            c[key].on_update(self.guard(self._on_guidance))

    def guidance_from_controls(self) -> GuidanceParams:
        """The GuidanceParams the guidance controls show (validated by the schema)."""
        return guidance_panel.read(self.guidance, self.owner.studio.state.guidance)

    def _on_guidance(self, event: Any) -> None:
        state = self.owner.studio.state
        try:
            params = self.guidance_from_controls()
            if params.scheduler == "ddim" and params.steps > 100:
                raise ValueError("DDIM takes at most 100 steps")
        except ValueError:
            guidance_panel.show(self.guidance, state.guidance)  # the values in use, not a half-typed one
            raise
        state.set_guidance(params)
        compare = self.controls["g_compare"].value
        state.set_compare_guidance(params.replace(mode="none" if compare == "unguided" else compare))

    def _scene_controls(self) -> None:
        gui, c, studio = self.client.gui, self.controls, self.owner.studio
        scene = studio.scene
        from sim import VIEWS

        with gui.add_folder("Scene", expand_by_default=False):
            c["ob_cat"] = gui.add_dropdown("obstacle", OBSTACLE_CATEGORIES, initial_value="box")
            c["ob_add"] = gui.add_button("Add obstacle (auto place)")
            c["ob_mesh"] = gui.add_text("mesh file (.obj/.stl)", "")
            c["ob_mesh_add"] = gui.add_button("Add mesh obstacle")
            c["distractor"] = gui.add_button("Add distractor")
            c["gizmo"] = gui.add_checkbox("drag obstacles (gizmo)", False)
            c["view"] = gui.add_dropdown("camera view", tuple(VIEWS), initial_value=studio.state.loop.envs[0].camera.name)
            c["clouds"] = gui.add_checkbox("show clouds", scene.show_clouds)
            c["clean"] = gui.add_checkbox("show A_0|k (clean estimate)", scene.show_clean)
            c["scrub_on"] = gui.add_checkbox("hold denoising step", False)
            c["scrub"] = gui.add_slider("denoising step", 0, studio.state.guidance.steps, 1, 0)  # 0..steps in use
        c["ob_add"].on_click(self.guard(lambda e: self._added(studio.state.add_obstacle(c["ob_cat"].value))))
        c["ob_mesh_add"].on_click(self.guard(lambda e: self._added(studio.state.add_obstacle(c["ob_mesh"].value.strip()))))
        c["distractor"].on_click(self.guard(lambda e: self._added(studio.state.add_distractor())))
        c["gizmo"].on_update(self.guard(lambda e: self.owner.set_gizmos(self, bool(c["gizmo"].value))))
        c["view"].on_update(self.guard(lambda e: studio.state.set_camera(c["view"].value)))
        c["clouds"].on_update(self.guard(lambda e: self._scene_flag("show_clouds", c["clouds"].value)))
        c["clean"].on_update(self.guard(lambda e: self._scene_flag("show_clean", c["clean"].value)))

        def scrub(event: Any) -> None:
            scene.scrub = int(c["scrub"].value) if c["scrub_on"].value else None

        c["scrub_on"].on_update(self.guard(scrub))
        c["scrub"].on_update(self.guard(scrub))

    def _scene_flag(self, name: str, value: bool) -> None:
        scene = self.owner.studio.scene
        setattr(scene, name, bool(value))
        scene.force_redraw()

    def _added(self, name: str) -> None:
        self.client.add_notification("Added", f"{name} is in both scenes", auto_close_seconds=3.0)
        if self.controls["gizmo"].value:
            self.owner.set_gizmos(self, True)

    def _on_run(self, event: Any) -> None:
        studio = self.owner.studio
        action = self.controls["run"].value
        if action == "Start":
            studio.runner.start()
        elif action == "Pause":
            studio.runner.pause()
        elif action == "Step":
            studio.runner.single_step()
        elif action == "Reset":
            studio.runner.pause()
            studio.state.reset(int(self.controls["seed"].value))

    def _on_task(self, task: str) -> None:
        studio = self.owner.studio
        studio.runner.pause()
        studio.state.set_task(task)
        if studio.teleop is not None:
            studio.teleop.reset(task=task)

    def _on_mode(self, event: Any) -> None:
        studio = self.owner.studio
        mode = self.controls["mode"].value
        if mode == "Collect" and studio.teleop is None:
            self.controls["mode"].value = "Deploy"
            raise RuntimeError("teleop is not available in this studio (studio.teleop missing)")
        studio.state.mode = mode
        if mode == "Collect":
            studio.runner.pause()
        studio.scene.set_mode(mode)
        if self.ee_gizmo is not None:
            self.ee_gizmo.visible = mode == "Collect"

    def _on_instruction(self, event: Any) -> None:
        from studio.language import ParseError

        studio = self.owner.studio
        text = self.controls["text"].value.strip()
        try:
            studio.state.apply_plan(text)
        except ParseError as exc:
            self.client.add_notification("Instruction not understood", str(exc), color="yellow",
                                         auto_close_seconds=8.0)
            return
        studio.runner.pause()
        studio.state.reset()
        studio.runner.start()

    def _train_and_record(self) -> None:
        gui, c = self.client.gui, self.controls
        with gui.add_folder("Train and record", expand_by_default=False):
            c["epochs"] = gui.add_number("epochs", 50, min=1, max=5000, step=1)
            c["train"] = gui.add_button("Train on collected demos")
            c["train_status"] = gui.add_markdown(self.owner.train_text())
            c["record"] = gui.add_button("Start recording")
            c["record_status"] = gui.add_markdown("")
        c["train"].on_click(self.guard(lambda e: self.owner.start_training(int(c["epochs"].value))))
        c["record"].on_click(self.guard(self._on_record))

    def _on_record(self, event: Any) -> None:
        scene = self.owner.studio.scene
        if scene.recorder is None:
            scene.start_recording()
            self.controls["record"].label = "Stop and save recording"
            self.controls["record_status"].content = "recording..."
        else:
            paths = scene.stop_recording(self.owner.studio.data / "recordings")
            self.controls["record"].label = "Start recording"
            self.controls["record_status"].content = "saved " + ", ".join(f"`{p}`" for p in paths)

    # ----- periodic refresh -----
    def refresh(self, status: str, plan: str, cost: tuple, clearance: tuple, train: str) -> None:
        self.status.content = status
        for plot, data in ((self.cost_plot, cost), (self.clear_plot, clearance)):
            plot.data = data
            scales = _scales(data)
            if scales != plot.scales:  # a flat curve's auto range repeats one tick label ("0.374 0.374")
                plot.scales = scales
        if self.authorised:
            self.controls["plan"].content = plan
            self.controls["train_status"].content = train
        if self.ee_gizmo is not None:
            collecting = self.owner.studio.state.mode == "Collect"
            if self.ee_gizmo.visible != collecting:
                self.ee_gizmo.visible = collecting


class Panels:
    """The GUI of every client; see the module docstring for who gets which controls."""

    def __init__(self, server: Any, studio: Any, *, refresh_hz: float = 2.0) -> None:
        self.server, self.studio = server, studio
        self.clients: dict[int, _ClientPanel] = {}
        self._gizmos: dict[str, Any] = {}
        self.training = TrainingJob(studio.data / "train")
        self._lock = threading.Lock()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        studio.state.listeners.append(self._on_state)
        self._period = 1.0 / refresh_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="studio-panels", daemon=True)
        self._thread.start()

    def _connect(self, client: Any) -> None:
        panel = _ClientPanel(self, client)
        with self._lock:
            self.clients[client.client_id] = panel

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            panel = self.clients.pop(client.client_id, None)
        if panel is not None and self.studio.teleop is not None:  # its teleop panel and gizmo stop updating
            self.studio.teleop.remove_listeners(panel.listener_owner)

    def close(self) -> None:
        self._stop.set()

    def _on_state(self, what: str) -> None:
        """Show guidance set elsewhere (HTTP API, another control, a task switch) in every token
        holder's controls: the numbers on screen are the ones in use."""
        if what not in ("guidance", "reset"):
            return
        g = self.studio.state.guidance
        with self._lock:
            panels = [p for p in self.clients.values() if p.authorised and getattr(p, "guidance", None)]
        for panel in panels:
            guidance_panel.show(panel.guidance, g)
            scrub = panel.controls.get("scrub")
            if scrub is not None and scrub.max != g.steps:  # the scrubber spans the sampler's steps
                scrub.value = min(scrub.value, g.steps)
                scrub.max = g.steps
        if what == "reset" and self._gizmos:  # the obstacles they held may be gone (a task switch)
            for handle in self._gizmos.values():
                handle.remove()
            self._gizmos.clear()
            for panel in panels:
                if panel.controls.get("gizmo") is not None:
                    panel.controls["gizmo"].value = False

    # ----- texts -----
    def header_text(self) -> str:
        src = self.studio.state.source
        banner = (f"**⚠ UNTRAINED POLICY** (random weights; no checkpoint in `studio/checkpoints/{self.studio.state.task}/` yet)"
                  if src.untrained else f"policy: {src.label}")
        if self.studio.state.mode == "Collect":
            return ("### Lan-o3dp Studio\n**Collect**: drive the arm (the Teleoperation panel, the gizmo on the "
                    f"hand, or the device page) and record demonstrations.\n\n{banner}")
        return (f"### Lan-o3dp Studio\nLeft: **guided** (cost guidance keeps the arm away from obstacles). "
                f"Right: **unguided**. Same seed, same noise.\n\n{banner}")

    def plan_text(self) -> str:
        plan = self.studio.state.plan
        if not plan:
            return "no instruction yet"
        warn = "".join(f"\n- ⚠ {w}" for w in plan["warnings"])
        warn += "".join(f"\n- {c}" for c in plan.get("changes", []))
        return (f"**plan** skill `{plan['skill']}` · targets {', '.join(plan['targets'])} · "
                f"obstacles {', '.join(plan['obstacles']) or 'none'} ({plan['source']}){warn}")

    def status_text(self) -> str:
        st, runner = self.studio.state, self.studio.runner
        if st.mode == "Collect" and self.studio.teleop is not None:  # the rollouts are paused: say what is live
            from studio.teleop.panel import status_markdown

            return "**Collect** · the policy is paused\n\n" + status_markdown(self.studio.teleop.state_message())
        snap = st.snapshot()
        run = "running" if runner.running else ("done" if snap["done"] else "paused")
        inf = snap["last_inference_s"]
        lines = [f"**{st.task}** · seed {st.seed} · {run} · step {snap['control_step']} · "
                 f"sim {snap['sim_time']:.1f} s · real-time factor {runner.real_time_factor:.2f} · "
                 f"inference {'-' if inf is None else f'{inf * 1000:.0f} ms'}"]
        if runner.error:
            lines.append(f"⚠ {runner.error}")
        for side in snap["sides"]:
            clear = "-" if side["min_clearance"] is None else f"{side['min_clearance'] * 100:.1f} cm"
            lines.append(f"- **{side['label']}** ({side['guidance']['mode']}, rho {side['guidance']['rho']:.3f}): "
                         f"collisions {collisions_text(side['collisions'], side['collision_parts'])} · min clearance {clear} · "
                         f"{'SUCCESS' if side['success'] else ('failed' if side['done'] else 'not done yet')}")
        return "\n".join(lines)

    def train_text(self) -> str:
        if not self.training.status:
            return f"demos of this task go to `{self.studio.demos_root / (self.studio.state.task + '.zarr')}`"
        return self.training.status

    # ----- plots -----
    def plot_data(self) -> tuple[tuple, tuple]:
        st = self.studio.state
        inf = st.loop.last_inference
        if inf is not None and inf.result.history is not None:
            cost = inf.result.history.cost  # (K, B)
            x = np.arange(len(cost), dtype=float)
            cost_data = (x, *[np.nan_to_num(cost[:, i], nan=0.0) for i in range(cost.shape[1])])
        else:
            z = np.zeros(1)
            cost_data = (z, z, z)
        traces = st.traces
        n = min(len(t.steps) for t in traces) if traces else 0
        if n:
            x = np.asarray(traces[0].steps[:n], float)
            clear = (x, *[np.nan_to_num(np.asarray(t.clearance[:n], float), nan=0.0, posinf=0.0) for t in traces])
        else:
            z = np.zeros(1)
            clear = (z, z, z)
        return cost_data, clear

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self._poll_training()
                status, plan, train = self.status_text(), self.plan_text(), self.train_text()
                cost, clear = self.plot_data()
                header = self.header_text()
                with self._lock:
                    panels = list(self.clients.values())
                for panel in panels:
                    panel.header.content = header
                    panel.refresh(status, plan, cost, clear, train)
            except Exception:
                import traceback

                traceback.print_exc()

    # ----- gizmos -----
    def set_gizmos(self, panel: _ClientPanel, on: bool) -> None:
        """Transform controls on every obstacle of the guided side, in that client's scene only."""
        for handle in self._gizmos.values():
            handle.remove()
        self._gizmos.clear()
        if not on:
            return
        from studio.web.scene import SIDE_OFFSET_Y

        state = self.studio.state
        frame = state.frame
        offset = np.array([0.0, SIDE_OFFSET_Y[0], 0.0])
        for name, (_spec, role, pos, _wxyz) in frame.sides[0].objects.items():
            if role != "obstacle":
                continue
            handle = panel.client.scene.add_transform_controls(
                f"/gizmo/{name}", scale=0.18, position=pos + offset, disable_rotations=True, depth_test=False)

            def moved(event: Any, name: str = name, handle: Any = handle) -> None:
                p = np.asarray(handle.position) - offset
                state.move_object(name, p)

            handle.on_update(panel.guard(moved))
            self._gizmos[name] = handle

    # ----- training -----
    def start_training(self, epochs: int) -> None:
        """``lan-o3dp train`` on this task's collected demos, in the background; loads the result."""
        task = self.studio.state.task
        self.training.start(task, self.studio.demos_root / f"{task}.zarr", epochs)

    def _poll_training(self) -> None:
        checkpoint = self.training.poll()
        if checkpoint is None:
            return
        self.studio.runner.pause()
        try:
            self.studio.state.load_checkpoint(checkpoint)
        except ValueError as exc:  # a checkpoint the studio's envs cannot feed: keep the running policy
            self.training.loaded(checkpoint, exc)
            return
        self.training.loaded(checkpoint)
