"""The viser scene: both workcells side by side, the segmented clouds, C_ob and Q*, denoising.

Per side (offset along y, the guided side on the left of the default view):

- the Panda from pybullet_data's URDF (yourdfpy with a ``package://`` handler, ViserUrdf), its
  big meshes decimated for software WebGL,
  joint states interpolated between control steps; objects as meshes; the table;
- object-centric clouds coloured by role (targets green/teal, obstacles red), the closest
  obstacle point ``C_ob`` and the Q* region around it (a sphere, or a cylinder with ``xy_only``);
- the denoising animation of the last inference: ``A_k`` at every denoising step (or
  ``A_0|k`` on a toggle) sharpening from noise into the plan, the executed steps drawn
  bold and the rest of the horizon faint, then the executed path as a trail;
- a label with the side's settings and live figures.

Updates run in one thread at ``hz`` (20..60: viser sends in 60 Hz windows; an unthrottled
loop starves it), reading :attr:`studio.web.state.StudioState.frame` snapshots only, never
pybullet, so a long inference never stalls the view.
"""

from __future__ import annotations

import base64
import functools
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from studio.web.state import SIDE_LABELS, Frame, StudioState

SIDE_OFFSET_Y = (-0.85, 0.85)  # guided left, unguided right (default view looks along -x)
SIDE_COLOURS = ((30, 120, 255), (255, 140, 0))  # plan colour of each side
TARGET_COLOURS = ((40, 200, 90), (0, 190, 200), (150, 220, 60))
OBSTACLE_COLOUR = (230, 40, 40)
TABLE_COLOUR = (200, 175, 140)


# Triangles of each visual mesh of the drawn Panda at most. Its meshes hold 103k triangles, 78k
# of them in six, textured: in software WebGL (a laptop with no GPU driver, a remote desktop,
# headless Chromium) a page with the two robots drew a frame every 3 s. Textures baked into vertex
# colours gave 9 frames a second, and the meshes cut to this as well (20k triangles) 26-34.
VIEW_TRIANGLES = 1000


def panda_urdf(triangles: int | None = VIEW_TRIANGLES) -> Any:
    """pybullet_data's Panda as a yourdfpy URDF, ``package://`` resolved against its folder, each
    visual mesh decimated to at most ``triangles`` (``None``: the original meshes)."""
    urdf = _load_panda_urdf()
    if triangles is not None:  # copies: nothing a caller does to its URDF reaches the cache
        urdf.scene.geometry.update({name: m.copy() for name, m in _decimated_meshes(triangles).items()})
    return urdf


@functools.lru_cache(maxsize=2)
def _decimated_meshes(triangles: int) -> dict[str, Any]:
    """The Panda's visual meshes with their textures and material colours baked into linear
    vertex colours (as glTF and three.js take them), duplicate vertices merged, and those over
    ``triangles`` reduced to it (open3d's quadric decimation)."""
    import trimesh

    from sim.robot import decimate_mesh

    out = {}
    for name, mesh in _load_panda_urdf().scene.geometry.items():
        vertices, faces, colours = decimate_mesh(mesh.vertices, mesh.faces, triangles, colours=_linear_colours(mesh),
                                                 merge=True)
        small = trimesh.Trimesh(vertices, faces, process=False)
        rgb = np.round(np.clip(colours, 0.0, 1.0) * 255.0).astype(np.uint8)
        small.visual = trimesh.visual.ColorVisuals(small, vertex_colors=np.hstack([rgb, np.full((len(rgb), 1), 255, np.uint8)]))
        out[name] = small
    return out


def _linear_colours(mesh: Any) -> np.ndarray:
    """(n, 3) linear RGB per vertex, as three.js draws the mesh loaded from glTF: its texture at
    each vertex's texture coordinate (sRGB, made linear) times its material's colour (glTF's
    base colour factor, linear), or that colour alone, or its own vertex colours."""
    import trimesh

    visual = mesh.visual
    material = getattr(visual, "material", None)
    if material is None:
        return np.asarray(visual.vertex_colors, np.float64)[:, :3] / 255.0
    factor = np.asarray(material.main_color, np.float64)[:3] / 255.0
    if getattr(material, "image", None) is None or getattr(visual, "uv", None) is None:
        return np.tile(factor, (len(mesh.vertices), 1))
    srgb = np.asarray(trimesh.visual.color.uv_to_color(visual.uv, material.image), np.float64)[:, :3] / 255.0
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4) * factor


def _load_panda_urdf() -> Any:
    import pybullet_data
    import yourdfpy

    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    root = path.parent

    def handler(fname: str) -> str:
        if fname.startswith("package://"):
            rest = fname[len("package://"):]
            candidate = root / rest
            if not candidate.exists() and "/" in rest:  # package://<pkg>/meshes/... -> <root>/meshes/...
                candidate = root / rest.split("/", 1)[1]
            return str(candidate)
        return fname if Path(fname).is_absolute() else str(root / fname)

    return yourdfpy.URDF.load(str(path), load_meshes=True, build_scene_graph=True, filename_handler=handler)


def _rgb(spec: Any) -> tuple[int, int, int]:
    from sim.vocabulary import COLORS

    r, g, b, _ = COLORS.get(spec.color, (0.6, 0.6, 0.6, 1.0))
    return int(r * 255), int(g * 255), int(b * 255)


def failure_reason(figures: Any) -> str:
    """Why a finished side failed, in words: the env's reason (a spill, off the table, the IK),
    else the step limit (with the contacts it made, if any)."""
    if figures.reason:
        return figures.reason
    touched = f", {figures.collisions} steps in contact" if figures.collisions else ""
    return f"time limit ({figures.step} steps){touched}"


def _cm(metres: float) -> str:
    return "-" if not np.isfinite(metres) else f"{metres * 100:.1f} cm"


def _wxyz_from_matrix(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(m).as_quat()
    return np.array([w, x, y, z])


class _SideNodes:
    """The scene nodes of one side."""

    def __init__(self, server: Any, index: int, urdf: Any, *, root: str | None = None, offset_y: float | None = None,
                 label: str | None = None, visible: bool = True) -> None:
        from viser.extras import ViserUrdf

        self.index = index
        self.root = root or f"/side{index}"
        self.server = server
        scene = server.scene
        self.frame_node = scene.add_frame(self.root, show_axes=False, visible=visible,
                                          position=(0.0, SIDE_OFFSET_Y[index] if offset_y is None else offset_y, 0.0))
        scene.add_box(f"{self.root}/table", color=TABLE_COLOUR, dimensions=(1.3, 1.5, 0.05),
                      position=(0.45, 0.0, -0.025), receive_shadow=True)
        self.robot = ViserUrdf(server, urdf, root_node_name=f"{self.root}/robot")
        self.objects: dict[str, Any] = {}
        self.object_versions: dict[str, Any] = {}
        self.clouds: dict[str, Any] = {}
        self.c_ob = scene.add_icosphere(f"{self.root}/c_ob", radius=0.012, color=(255, 0, 0), visible=False)
        self.q_sphere = scene.add_icosphere(f"{self.root}/q_star", radius=1.0, color=(255, 60, 60), opacity=0.18,
                                            visible=False, cast_shadow=False)
        self.q_cyl = scene.add_cylinder(f"{self.root}/q_star_xy", radius=1.0, height=0.8, color=(255, 60, 60),
                                        opacity=0.15, visible=False, cast_shadow=False)  # viser's cylinders stand along z
        self._q_star = -1.0
        self.plan_line: Any = None
        self.plan_points: Any = None
        self.sampled_line: Any = None  # mode project: the plan as sampled, before the correction
        self.trail: Any = None
        # sized in the scene, not on screen: the two sides' labels (1.7 m apart) never overlap,
        # whatever the window's width or the camera's distance
        self.label = scene.add_label(f"{self.root}/label", label or SIDE_LABELS[index], position=(0.3, 0.0, 0.95),
                                     font_size_mode="scene", font_scene_height=0.06, anchor="bottom-center")
        self.frustum: Any = None
        self.cloud_highlight: set[str] = set()
        self._last_trail_len = -1

    # ----- objects -----
    def sync_objects(self, side: Any) -> None:
        """Create, replace or remove object meshes to match ``side.objects`` (on a version change)."""
        from sim.objects import object_mesh

        scene = self.server.scene
        for name in list(self.objects):
            if name not in side.objects or self.object_versions[name] is not side.objects[name][0]:
                self.objects.pop(name).remove()
                self.object_versions.pop(name)
        for name, (spec, role, pos, wxyz) in side.objects.items():
            if name in self.objects:
                continue
            mesh = object_mesh(spec).copy()
            mesh.visual.face_colors = (*_rgb(spec), 255)
            self.objects[name] = scene.add_mesh_trimesh(f"{self.root}/objects/{name}", mesh, position=pos, wxyz=wxyz)
            self.object_versions[name] = spec
        for name in list(self.clouds):
            if name not in side.clouds:
                self.clouds.pop(name).remove()

    def update_objects(self, side: Any) -> None:
        for name, (_spec, _role, pos, wxyz) in side.objects.items():
            node = self.objects.get(name)
            if node is not None:
                node.position, node.wxyz = pos, wxyz

    def update_clouds(self, side: Any, show: bool) -> None:
        scene = self.server.scene
        targets = [n for n, o in side.objects.items() if o[1] == "target"]
        for name, pts in side.clouds.items():
            role = side.objects[name][1] if name in side.objects else "other"
            if role == "target":
                colour = TARGET_COLOURS[targets.index(name) % len(TARGET_COLOURS)]
            elif role == "obstacle":
                colour = OBSTACLE_COLOUR
            else:
                colour = (160, 160, 160)
            size = 0.011 if name in self.cloud_highlight else 0.007
            if len(pts) == 0:
                pts = np.zeros((1, 3), np.float32)
            node = self.clouds.get(name)
            if node is not None and node.points.shape == pts.shape and node.point_size == size:
                node.points, node.visible = np.asarray(pts, np.float32), show
                continue
            self.clouds[name] = scene.add_point_cloud(f"{self.root}/clouds/{name}", np.asarray(pts, np.float32),
                                                      colors=colour, point_size=size, point_shape="circle",
                                                      visible=show)

    def update_camera(self, camera: Any, show: bool) -> None:
        if self.frustum is not None:
            self.frustum.remove()
        t = camera.world_T_camera
        k = camera.intrinsics
        fov = 2 * np.arctan(0.5 * k.height / k.fy)
        self.frustum = self.server.scene.add_camera_frustum(
            f"{self.root}/camera", fov=float(fov), aspect=k.width / k.height, scale=0.06,
            color=(120, 120, 160), thickness=2.0, thickness_units="screen", wxyz=_wxyz_from_matrix(t[:3, :3]), position=t[:3, 3], visible=show)

    # ----- guidance and plan -----
    def update_guidance(self, c_ob: np.ndarray | None, params: Any, show: bool) -> None:
        visible = c_ob is not None and show
        q = max(float(params.q_star), 1e-3)
        if q != self._q_star:  # rebuild at the new radius (scaling a unit sphere did not show in Chromium)
            self._q_star = q
            scene = self.server.scene
            self.q_sphere.remove()
            self.q_cyl.remove()
            self.q_sphere = scene.add_icosphere(f"{self.root}/q_star", radius=q, color=(255, 70, 70), opacity=0.3,
                                                visible=False, cast_shadow=False, receive_shadow=False)
            self.q_cyl = scene.add_cylinder(f"{self.root}/q_star_xy", radius=q, height=0.8, color=(255, 70, 70),
                                            opacity=0.25, visible=False, cast_shadow=False, receive_shadow=False)  # viser's cylinders stand along z
        self.c_ob.visible = visible
        self.q_sphere.visible = visible and not params.xy_only and params.active
        self.q_cyl.visible = visible and params.xy_only and params.active
        if c_ob is None:
            return
        self.c_ob.position = c_ob
        self.q_sphere.position = c_ob
        self.q_cyl.position = (c_ob[0], c_ob[1], 0.4)

    def update_plan(self, positions: np.ndarray, start: int, n_exec: int, sharpness: float) -> None:
        """Draw one trajectory ``positions (Ta, 3)``: executed steps bold, the rest faint."""
        scene = self.server.scene
        base = np.array(SIDE_COLOURS[self.index], float)
        grey = np.array((150, 150, 150), float)
        colour = (grey + (base - grey) * sharpness).astype(np.uint8)
        faint = (colour * 0.45 + 255 * 0.55).astype(np.uint8)
        seg = np.stack([positions[:-1], positions[1:]], axis=1)  # (Ta-1, 2, 3)
        executed = np.zeros(len(seg), bool)
        executed[start:start + n_exec - 1] = True
        colours = np.where(executed[:, None, None], colour[None, None], faint[None, None]).repeat(2, axis=1)
        point_colours = np.tile(faint, (len(positions), 1))
        point_colours[start:start + n_exec] = colour
        seg, points = seg.astype(np.float32), positions.astype(np.float32)
        if self.plan_line is not None and self.plan_line.points.shape == seg.shape:
            self.plan_line.points, self.plan_line.colors = seg, colours  # update in place: smaller messages
            self.plan_points.points, self.plan_points.colors = points, point_colours
            return
        self.plan_line = scene.add_line_segments(f"{self.root}/plan/line", seg, colours,
                                                 thickness=4.0, thickness_units="screen")
        self.plan_points = scene.add_point_cloud(f"{self.root}/plan/points", points,
                                                 colors=point_colours, point_size=0.014, point_shape="circle")

    def update_sampled(self, positions: np.ndarray | None) -> None:
        """Draw (``(Ta, 3)``) or hide (None) the plan as the policy sampled it, dashed grey under the
        corrected one: what the project mode moved, and by how much."""
        if positions is None:
            if self.sampled_line is not None:
                self.sampled_line.visible = False
            return
        seg = np.stack([positions[:-1], positions[1:]], axis=1)[::2].astype(np.float32)  # every other: dashed
        if self.sampled_line is not None and self.sampled_line.points.shape == seg.shape:
            self.sampled_line.points, self.sampled_line.visible = seg, True
            return
        if self.sampled_line is not None:
            self.sampled_line.remove()
        self.sampled_line = self.server.scene.add_line_segments(f"{self.root}/plan/sampled", seg, (120, 120, 120),
                                                                thickness=2.5, thickness_units="screen")

    def clear_episode(self) -> None:
        """Remove the last episode's plan, its sampled twin and the trail (a reset or a scene edit;
        what still holds is drawn again at the next update)."""
        for attr in ("trail", "plan_line", "plan_points", "sampled_line"):
            handle = getattr(self, attr)
            if handle is not None:
                handle.remove()
                setattr(self, attr, None)
        self._last_trail_len = -1

    def update_trail(self, trail: np.ndarray) -> None:
        if len(trail) == self._last_trail_len or len(trail) < 2:
            return
        self._last_trail_len = len(trail)
        seg = np.stack([trail[:-1], trail[1:]], axis=1).astype(np.float32)
        self.trail = self.server.scene.add_line_segments(f"{self.root}/trail", seg, (40, 40, 40),
                                                         thickness=3.0, thickness_units="screen")


class Scene:
    """Keeps the viser scene in step with the studio's state, at ``hz`` updates per second."""

    def __init__(self, server: Any, state: StudioState, runner: Any, *, hz: float = 30.0, teleop: Any = None,
                 environment_map: str | None = None) -> None:
        if not 1 <= hz <= 60:
            raise ValueError(f"scene rate must be within 1..60 Hz (viser sends in 60 Hz windows), got {hz=}")
        self.server, self.state, self.runner, self.teleop = server, state, runner, teleop
        self.period = 1.0 / hz
        self.show_clouds = True
        self.show_clean = False  # draw A_0|k instead of A_k
        self.show_camera = True
        self.scrub: int | None = None  # a fixed denoising step to show (presenter mode)
        self.updates = 0  # frames pushed (the page counts what it receives; see the benchmark)
        self.skipped = 0  # update periods passed with no viewer connected
        self._resume = False  # set while updates are skipped
        self.update_ms = 0.0  # moving average of the time one pushed update takes
        self.animation_fraction = 0.7  # of the interval until the next inference
        self.mode = "Deploy"
        self.recorder: Any = None
        server.scene.set_up_direction("+z")
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)  # shadows cost a lot in software WebGL
        # No image-based lighting unless asked for: in software WebGL the running studio's page drew
        # 0.5-0.8 frames a second with viser's default map and 3.5-3.9 without (docs/results.md section 7).
        server.scene.configure_environment_map(hdri=environment_map)
        urdf = panda_urdf()
        self.sides = [_SideNodes(server, i, urdf) for i in range(len(SIDE_LABELS))]
        self.teleop_nodes: _SideNodes | None = None
        self._teleop_frame: Any = None
        self._teleop_shown: tuple | None = None
        if teleop is not None:
            self.teleop_nodes = _SideNodes(server, 0, urdf, root="/teleop", offset_y=0.0, label="COLLECT (teleop)",
                                           visible=False)
            teleop.add_listener(self._on_teleop_tick)
        self._version = -1
        self._frame_seq = -1
        self._inference_seq = -1
        self._anim_start = 0.0
        self._anim_frame = -1
        self._prev_joints: list[np.ndarray] | None = None
        self._sent_cfg: dict[int, np.ndarray] = {}  # per side, the robot configuration last sent to viser
        self._joints_from_wall = 0.0
        self._step_wall = 0.1  # measured wall seconds per control step
        self._camera_version = None
        server.on_client_connect(self._on_connect)
        state.listeners.append(self._on_state)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="studio-scene", daemon=True)
        self._thread.start()

    @staticmethod
    def _on_connect(client: Any) -> None:
        # in front of both workcells, far enough that both tables stay left of the 400 px panel
        # at 1280x800
        client.camera.position = (2.8, 0.75, 1.5)
        client.camera.look_at = (0.3, 0.75, 0.05)
        client.camera.up_direction = (0.0, 0.0, 1.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _on_state(self, what: str) -> None:
        """A guidance edit shows in the labels at once, paused or not (the next update redraws them)."""
        if what == "guidance":
            self._frame_seq = -1

    # ----- loop -----
    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            t0, skipped = time.perf_counter(), self.skipped
            try:
                self.update()
            except Exception:  # never let the view thread die in front of an audience
                import traceback

                traceback.print_exc()
            if self.skipped == skipped:  # the average is of updates pushed, not of periods skipped
                self.update_ms = 0.9 * self.update_ms + 0.1 * (time.perf_counter() - t0) * 1000
            next_t += self.period
            delay = next_t - time.perf_counter()
            if delay < 0.25 * self.period:  # behind: leave viser's sender room rather than starve it
                next_t = time.perf_counter() + 0.25 * self.period
                delay = 0.25 * self.period
            self._stop.wait(delay)

    def _on_teleop_tick(self, message: dict) -> None:
        """Teleop's loop thread, after each tick: snapshot its simulation (only while collecting)."""
        if self.mode != "Collect":
            return
        from studio.web.state import SideFrame

        env = self.teleop.env
        robot = env.robot
        objects = {}
        for name, o in env.objects.items():
            pos, quat = env.object_pose(name)
            objects[name] = (o.spec, o.role, np.asarray(pos, np.float32),
                             np.array([quat[3], quat[0], quat[1], quat[2]], np.float32))
        self._teleop_frame = SideFrame(np.asarray(robot.joint_positions(), np.float32), objects, {},
                                       np.asarray(message.get("ee_position", (0, 0, 0)), np.float32),
                                       np.zeros((0, 3), np.float32))

    def _update_teleop(self) -> None:
        nodes, side = self.teleop_nodes, self._teleop_frame
        if nodes is None or side is None:
            return
        key = tuple(sorted(side.objects))
        if key != self._teleop_shown:
            nodes.sync_objects(side)
            self._teleop_shown = key
        nodes.update_objects(side)
        q = side.joints
        nodes.robot.update_cfg(np.concatenate([q[:7], q[7:8]]))
        msg = self.teleop.state_message()
        nodes.label.text = (f"COLLECT (teleop) · {msg.get('task', '')} · episodes {msg.get('episodes', 0)}"
                            f"/{msg.get('target_episodes', '')} · {'REC' if msg.get('recording') else 'not recording'}")

    def update(self) -> None:
        """Push one scene update from the latest frame; nothing while no viewer is connected and
        nothing is recorded (a client that connects gets viser's stored scene, then the next update)."""
        recorder = self.recorder  # read once: stop_recording runs on another thread
        if recorder is None and not self.server.get_clients():
            self.skipped += 1
            self._resume = True
            return
        if self._resume:  # the first update after a gap: draw the latest pose at once, no glide from before it
            self._resume = False
            self._frame_seq = self._anim_frame = -1
            self._cur_joints = None
        if self.mode == "Collect" and self.teleop_nodes is not None:
            self._update_teleop()
            self.updates += 1
            return
        frame: Frame | None = self.state.frame
        if frame is None:
            return
        now = time.perf_counter()
        # No server.atomic(): holding it across a whole update blocks viser's sender thread.
        if frame.version != self._version:
            for nodes, side in zip(self.sides, frame.sides):
                nodes.sync_objects(side)
                nodes.clear_episode()
            self._version = frame.version
            self._frame_seq = -1
            self._anim_frame = -1
            self._sent_cfg.clear()
        if frame.seq != self._frame_seq:
            self._new_frame(frame, now)
        self._interpolate_robot(frame, now)
        self._animate(frame, now)
        if recorder is not None:
            recorder.insert_sleep(self.period)
        self.updates += 1

    def _new_frame(self, frame: Frame, now: float) -> None:
        if self._frame_seq >= 0 and self._prev_joints is not None:
            self._step_wall = 0.7 * self._step_wall + 0.3 * min(max(now - self._joints_from_wall, 0.02), 2.0)
        self._prev_joints = getattr(self, "_cur_joints", None)
        self._cur_joints = [s.joints for s in frame.sides]
        self._joints_from_wall = now
        self._frame_seq = frame.seq
        plan = self.state.plan or {}
        highlight = set(plan.get("targets", [])) | set(plan.get("obstacles", []))
        for nodes, side in zip(self.sides, frame.sides):
            nodes.cloud_highlight = highlight
            nodes.update_objects(side)
            nodes.update_clouds(side, self.show_clouds)
            nodes.update_trail(side.trail)
        if self._camera_version != (frame.version, id(frame.camera), self.show_camera):
            for nodes in self.sides:
                nodes.update_camera(frame.camera, self.show_camera)
            self._camera_version = (frame.version, id(frame.camera), self.show_camera)
        inf = frame.inference
        for i, nodes in enumerate(self.sides):
            c_ob = None if inf is None or inf.c_ob is None else inf.c_ob[i]
            params = self.state.loop.sides[i].guidance if inf is None else inf.guidance[i]
            nodes.update_guidance(c_ob, params, self.show_clouds)
            nodes.label.text = self.side_text(i, inf)

    def side_text(self, i: int, inference: Any = None) -> str:
        """The label over side ``i``: its settings and figures (``inference``: the shown frame's)."""
        side = self.state.loop.sides[i]
        g, f = side.guidance, side.figures
        if g.projects:
            setting = f"GUIDED project (beyond the paper), margin {g.margin * 100:.1f} cm"
            proj = inference.projection[i] if inference is not None and len(inference.projection) > i else None
            if proj is not None and proj.active:
                n = inference.executed[i] if inference.executed else inference.n_executed
                setting += (f"\nplan moved: {_cm(float(np.min(proj.before)))} -> {_cm(float(np.min(proj.after)))}"
                            f" clear ({proj.part[int(np.argmin(proj.after))]}), {n} steps run")
        else:
            setting = "UNGUIDED" if not g.active else f"GUIDED {g.mode} rho={g.rho:.3f} Q*={g.q_star:.2f}"
        if g.active and g.cost == "carried" and not g.projects:
            held = inference.held if inference is not None else []
            setting += f" cost: {held[i]} + gripper" if len(held) > i and held[i] else " cost: gripper (nothing held)"
        if g.active and g.c_ob == "per_waypoint":
            setting += " C_ob per waypoint"
        clear = "-" if f.min_clearance == float("inf") else f"{f.min_clearance * 100:.1f} cm"
        done = "SUCCESS" if f.success else (f"failed: {failure_reason(f)}" if f.done else f"step {f.step}")
        return f"{setting}\ncollisions {f.collisions_text()} · min clearance {clear}\n{done}"

    def _interpolate_robot(self, frame: Frame, now: float) -> None:
        prev, cur = self._prev_joints, self._cur_joints
        alpha = 1.0 if prev is None else min(1.0, (now - self._joints_from_wall) / max(self._step_wall, 1e-3))
        for i, nodes in enumerate(self.sides):
            q = cur[i] if prev is None or len(prev[i]) != len(cur[i]) else prev[i] + alpha * (cur[i] - prev[i])
            cfg = np.concatenate([q[:7], q[7:8]])
            sent = self._sent_cfg.get(i)
            if sent is not None and sent.shape == cfg.shape and np.abs(sent - cfg).max() < 1e-6:
                continue  # a paused or finished side: re-sending the same pose cost ~20% of a core
            nodes.robot.update_cfg(cfg)
            self._sent_cfg[i] = cfg

    def _animate(self, frame: Frame, now: float) -> None:
        inf = frame.inference
        if inf is None or inf.result.history is None:
            return
        if frame.inference_seq != self._inference_seq:
            self._inference_seq = frame.inference_seq
            self._anim_start = now
            self._anim_frame = -1
        hist = inf.result.history
        k = len(hist.timesteps)
        if self.scrub is not None:
            index = min(max(int(self.scrub), 0), k)
        else:
            duration = max(0.4, self.animation_fraction * inf.n_executed * self._step_wall)
            index = min(k, int((now - self._anim_start) / duration * (k + 1)))
        if index == self._anim_frame:
            return
        self._anim_frame = index
        traj = hist.a0 if self.show_clean else hist.a_k
        for i, nodes in enumerate(self.sides):
            if inf.taken and not inf.taken[i]:  # this side runs its earlier plan: keep drawing that one
                continue
            positions = inf.result.actions[i, :, :3] if index >= k else traj[index, i, :, :3]
            n = inf.executed[i] if inf.executed else inf.n_executed
            nodes.update_plan(np.asarray(positions), inf.start, n, sharpness=index / k)
            proj = inf.projection[i] if len(inf.projection) > i else None
            moved = index >= k and proj is not None and proj.active and inf.result.sampled is not None
            nodes.update_sampled(np.asarray(inf.result.sampled[i, :, :3]) if moved else None)

    def force_redraw(self) -> None:
        """Redraw everything at the next update (after a display toggle)."""
        self._frame_seq = -1
        self._anim_frame = -1
        self._camera_version = None

    def set_mode(self, mode: str) -> None:
        """"Deploy": the two sides; "Collect": the teleop simulation in place of both."""
        self.mode = mode
        collect = mode == "Collect" and self.teleop_nodes is not None
        for nodes in self.sides:
            nodes.frame_node.visible = not collect
        if self.teleop_nodes is not None:
            self.teleop_nodes.frame_node.visible = collect
        self.force_redraw()

    # ----- recording -----
    def start_recording(self) -> None:
        """Record every scene update from now on (see :meth:`stop_recording`)."""
        self.recorder = self.server.get_scene_serializer()

    def stop_recording(self, folder: Path) -> list[Path]:
        """Write the recording as ``.viser`` and as a standalone HTML page; returns both paths."""
        recorder, self.recorder = self.recorder, None
        if recorder is None:
            raise RuntimeError("not recording")
        data = recorder.serialize()
        folder.mkdir(parents=True, exist_ok=True)
        stem = folder / f"{self.state.task}-{time.strftime('%Y%m%d-%H%M%S')}"
        viser_path, html_path = stem.with_suffix(".viser"), stem.with_suffix(".html")
        viser_path.write_bytes(data)
        html_path.write_text(embed_html(data))
        return [viser_path, html_path]

def embed_html(recording: bytes) -> str:
    """A standalone HTML page that plays a ``.viser`` recording (viser's client, data inline)."""
    import viser

    client = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text()
    data = base64.b64encode(recording).decode("ascii")
    script = f'<script>window.__VISER_EMBED_DATA__="{data}";window.__VISER_EMBED_CONFIG__={{darkMode:false}};</script>'
    head = client.index("</head>")
    return client[:head] + script + client[head:]
