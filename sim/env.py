"""The workcell environment: reset(seed) -> Observation, step(action) -> (Observation, StepInfo).

One pybullet client (DIRECT by default, ``gui=True`` for local debugging), physics at
240 Hz, control at ``240 / substeps`` Hz (10 Hz by default). A scene is a table, the
Panda and the task's objects, each with a unique name and a role:

- ``target``: conditions the policy (its cloud is the object-centric observation);
- ``obstacle``: added for avoidance experiments; its cloud feeds guidance (C_ob) and its
  contacts with the robot or the grasped object count as collisions;
- ``distractor``: clutter and look-alikes; ``content``: things inside others (the
  spheres the pour task pours).

Scene edits (add, move, remove objects) work between steps and are picked up by the
next observation, the collision accounting and the obstacle cloud.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pybullet as p

from sim import objects as lib
from sim.camera import Camera, make_camera
from sim.experts import ExpertStyle, expert_style, style_rng
from sim.experts import detour as detour_waypoints
from sim.perception import farthest_point_sample, scene_points, segment_points
from sim.robot import HAND_LINK, WORKSPACE_HIGH, WORKSPACE_LOW, Panda
from sim.rotations import rot6d_to_quat
from sim.follower import WaypointFollower
from sim.tasks.base import Task
from sim.types import ACTION_DIM, COLLISION_PARTS, COLLISION_PHASES, Observation, StepInfo
from sim.vocabulary import CATEGORIES, COLORS

PHYSICS_HZ = 240
IK_DIVERGED = 0.05  # metres of IK residual that count as an unreachable target
IK_PATIENCE = 20  # consecutive unreachable control steps that end an episode
ROLES = ("target", "obstacle", "distractor", "content")
TABLE_HALF = (0.65, 0.75, 0.025)  # half extents; top surface at z = 0
TABLE_CENTER = (0.45, 0.0, -0.025)
# An object whose centre leaves this box has fallen off the table. A target, obstacle or
# distractor falling off ends the episode; a task's content (pour's spheres) is only lost:
# parked below the arena, static, and no longer counted by the task.
LOST_PARK_Z = -2.0
ARENA_LOW = np.array([-0.3, -0.9, -0.08])
ARENA_HIGH = np.array([1.2, 0.9, 1.5])
DISTRACTOR_CATEGORIES = ("mug", "can", "cup", "block", "plate", "box", "bottle", "phone")


@dataclass
class SceneObject:
    spec: "lib.ObjectSpec"
    spawned: "lib.SpawnedObject"
    role: str

    @property
    def body(self) -> int:
        return self.spawned.body_id


@dataclass
class ObstacleRequest:
    """An obstacle for an episode: a category (or a mesh file) and where to put it.

    ``at`` None places it by the documented rule (:meth:`Env.auto_obstacle_xy`); with
    ``clear_robot`` the rule also keeps it clear of the robot at rest (the ``slide_clear`` rule).
    """

    category: str = "box"
    mesh_path: str | None = None
    at: tuple[float, float] | None = None
    scale: float = 1.0
    orientation: tuple[float, float, float, float] | None = None  # xyzw; None: as built (upright, yaw 0)
    clear_robot: bool = False

    def to_dict(self) -> dict:
        d = {"category": self.category, "mesh_path": self.mesh_path, "at": self.at, "scale": self.scale}
        if self.orientation is not None:
            d["orientation"] = list(self.orientation)
        if self.clear_robot:
            d["clear_robot"] = True
        return d

    @classmethod
    def parse(cls, spec: str, at: tuple[float, float] | None = None, scale: float = 1.0,
              *, clear_robot: bool = False) -> "ObstacleRequest":
        """A category from the vocabulary or a path to an OBJ/STL file, uniformly scaled by ``scale``."""
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"obstacle scale must be a positive number, got {scale!r}")
        if spec.lower().endswith((".obj", ".stl")):
            if not Path(spec).is_file():
                raise ValueError(f"obstacle mesh file {spec!r} does not exist")
            return cls(category="mesh", mesh_path=spec, at=at, scale=float(scale), clear_robot=clear_robot)
        if spec not in CATEGORIES:
            raise ValueError(
                f"unknown obstacle {spec!r}: give a category ({', '.join(CATEGORIES)}) or an .obj/.stl path"
            )
        return cls(category=spec, at=at, scale=float(scale), clear_robot=clear_robot)


@dataclass
class Perturbation:
    """Scene changes for the generalisation experiments."""

    clutter: int = 0  # number of distractors added around the targets
    similar: int = 0  # extra look-alikes of the first target (the instruction names the target)
    instance: bool = False  # a different instance (geometry) of each target's category

    def to_dict(self) -> dict:
        return {"clutter": self.clutter, "similar": self.similar, "instance": self.instance}

    @classmethod
    def named(cls, name: str | None) -> "Perturbation":
        table = {None: cls(), "none": cls(), "clutter": cls(clutter=4), "similar": cls(similar=2), "instance": cls(instance=True)}
        if name not in table:
            raise ValueError(f"unknown perturbation {name!r}; choose clutter, similar or instance")
        return table[name]


class Env:
    """The simulated workcell for one task."""

    def __init__(
        self,
        task: str | Task,
        *,
        camera: str = "front",
        n_points: int = 256,
        n_scene_points: int = 1024,
        image_size: tuple[int, int] | None = None,
        render: bool = True,
        scene_cloud: bool = False,
        depth_noise: bool = False,
        substeps: int = 24,
        gui: bool = False,
    ) -> None:
        from sim.tasks import make_task

        if n_points < 1:
            raise ValueError(f"n_points must be positive, got {n_points}")
        if substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {substeps}")
        self.task: Task = make_task(task) if isinstance(task, str) else task
        self.n_points = n_points
        self.n_scene_points = n_scene_points
        self.render_enabled = render
        self.scene_cloud_enabled = scene_cloud
        self.substeps = substeps
        self.image_size = image_size or self.task.image_size
        self.camera: Camera = make_camera(camera, width=self.image_size[0], height=self.image_size[1], noise=depth_noise)
        self.cid = p.connect(p.GUI if gui else p.DIRECT)
        self.objects: dict[str, SceneObject] = {}
        self.lost_contents: list[str] = []  # content that fell off the table this episode
        self.robot: Panda | None = None
        self.seed: int | None = None
        self.perturbation = Perturbation()
        self.obstacle_requests: list[ObstacleRequest] = []
        self.rng = np.random.default_rng(0)
        self._last_clouds: dict[str, np.ndarray] = {}
        self.step_count = 0
        self.instruction = ""

    # Properties -----------------------------------------------------------------------

    @property
    def control_hz(self) -> float:
        return PHYSICS_HZ / self.substeps

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def max_steps(self) -> int:
        return self.task.max_steps

    # Scene -----------------------------------------------------------------------------

    def _build_world(self) -> None:
        cid = self.cid
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / PHYSICS_HZ, numSolverIterations=60, physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=(0.78, 0.68, 0.55, 1), physicsClientId=cid)
        self.table = p.createMultiBody(0, col, vis, basePosition=TABLE_CENTER, physicsClientId=cid)
        p.changeDynamics(self.table, -1, lateralFriction=0.8, physicsClientId=cid)
        self.robot = Panda(cid)
        self.home_tcp = self.robot.tcp_pose()[0]
        self.objects = {}
        self._last_clouds = {}

    def add_object(self, spec: "lib.ObjectSpec", position, orientation=(0, 0, 0, 1), *, role: str = "distractor") -> str:
        """Spawn ``spec`` at ``position``; returns its name (unique in the scene)."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        if spec.name in self.objects:
            raise ValueError(f"an object named {spec.name!r} is already in the scene; names: {', '.join(self.objects)}")
        spawned = lib.spawn(self.cid, spec, np.asarray(position, float), np.asarray(orientation, float))
        self.objects[spec.name] = SceneObject(spec, spawned, role)
        return spec.name

    def remove_object(self, name: str) -> None:
        obj = self._get(name)
        if self.robot.grasped_body == obj.body:
            self.robot.release()
        lib.remove(self.cid, obj.spawned)
        del self.objects[name]
        self._last_clouds.pop(name, None)

    def move_object(self, name: str, position, orientation=None) -> None:
        """Teleport an object's local origin (the studio's gizmo); velocities are zeroed."""
        obj = self._get(name)
        if orientation is None:
            orientation = obj.spawned.pose(self.cid)[1]
        obj.spawned.set_pose(self.cid, np.asarray(position, float), np.asarray(orientation, float))

    def _get(self, name: str) -> SceneObject:
        if name not in self.objects:
            raise KeyError(f"no object named {name!r}; the scene has {', '.join(self.objects) or 'nothing'}")
        return self.objects[name]

    def set_role(self, name: str, role: str) -> None:
        """Give an object in the scene another role (the parser names an obstacle)."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        self._get(name).role = role

    def names_by_role(self, role: str) -> list[str]:
        return [n for n, o in self.objects.items() if o.role == role]

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the object's local origin (bottom centre): position, quaternion xyzw."""
        return self._get(name).spawned.pose(self.cid)

    def keypoint(self, name: str, key: str) -> np.ndarray:
        """A named keypoint of an object in the world frame (see ``sim.objects.keypoints``)."""
        points = self._get(name).spawned.keypoints_world(self.cid)
        if key not in points:
            raise KeyError(f"{name} has no keypoint {key!r}; keypoints: {', '.join(points)}")
        return points[key]

    def object_position(self, name: str) -> np.ndarray:
        return self.object_pose(name)[0]

    def unique_name(self, category: str) -> str:
        if category not in self.objects:
            return category
        i = 2
        while f"{category}_{i}" in self.objects:
            i += 1
        return f"{category}_{i}"

    def describe(self, name: str) -> str:
        """'the bowl', or 'the red bowl' when another object shares its category."""
        obj = self._get(name)
        same = [o for o in self.objects.values() if o.spec.category == obj.spec.category and o.role != "content"]
        return f"the {obj.spec.color} {obj.spec.category}" if len(same) > 1 else f"the {obj.spec.category}"

    def objects_json(self) -> list[dict]:
        """OBJECTS.json: the scene as the instruction parser reads it."""
        out = []
        for name, o in self.objects.items():
            if o.role == "content":
                continue
            out.append({"name": name, "category": o.spec.category, "color": o.spec.color,
                        "position": [round(float(v), 4) for v in self.object_position(name)]})
        return out

    # Free placement ----------------------------------------------------------------------

    def footprint_radius(self, name: str) -> float:
        lo, hi = p.getAABB(self._get(name).body, physicsClientId=self.cid)
        return 0.5 * float(np.hypot(hi[0] - lo[0], hi[1] - lo[1]))

    def free_xy(self, radius: float, *, low=(0.32, -0.38), high=(0.75, 0.38), margin: float = 0.03, tries: int = 200) -> np.ndarray | None:
        """A random xy on the table clear of every object by ``radius + margin``."""
        occupied = [(self.object_position(n)[:2], self.footprint_radius(n)) for n, o in self.objects.items() if o.role != "content"]
        for _ in range(tries):
            xy = self.rng.uniform(low, high)
            if all(np.linalg.norm(xy - c) > r + radius + margin for c, r in occupied):
                return xy
        return None

    def auto_obstacle_xy(self, name: str, clearance: float = 0.03, *, clear_robot: bool = False) -> np.ndarray:
        """The documented placement rule for obstacles (applied to the object ``name``).

        Start at the midpoint of the expert's transfer path (grasp -> place; for a
        single-target task, the home grasp point -> the target) and, while the obstacle's
        geometry comes within ``clearance`` (3 cm) of any target's (pybullet's closest
        points), slide it along the path's perpendicular in 1 cm steps, alternating
        sides. So the obstacle stands in the way of the demonstrated motion, while the
        targets stay free to grasp and place. ``clear_robot`` (the ``slide_clear`` rule) also
        keeps the same clearance from the robot at rest, its fixed base included: an obstacle
        that touches the pedestal before anything moves is a contact no plan can avoid.
        """
        start, end = self.task.path_endpoints(self)
        mid = 0.5 * (start + end)
        d = end - start
        perp = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
        body = self._get(name).body
        targets = [self._get(t).body for t in self.task.target_names(self)]
        if clear_robot:
            targets.append(self.robot.body)
        z = self._rest_height(name)
        for k in range(80):
            offset = (k + 1) // 2 * 0.01 * (1 if k % 2 else -1)
            xy = mid + perp * offset
            self.move_object(name, (xy[0], xy[1], z))
            p.performCollisionDetection(physicsClientId=self.cid)
            if not any(p.getClosestPoints(body, t, clearance, physicsClientId=self.cid) for t in targets):
                return xy
        raise ValueError(f"no place for obstacle {name!r} within 40 cm of the path that keeps {clearance} m from the targets"
                         + (" and the robot" if clear_robot else ""))

    def _add_obstacle(self, req: ObstacleRequest, index: int) -> str:
        name = self.unique_name("obstacle" if req.category == "mesh" else req.category)
        color = ("gray", "brown", "black", "silver", "purple")[index % 5]
        spec = lib.ObjectSpec(name=name, category=req.category, color=color, mesh_path=req.mesh_path, scale=req.scale)
        self.add_object(spec, (0.0, 0.0, -5.0 - index), role="obstacle")  # park, then place
        if req.orientation is not None:
            self.move_object(name, (0.0, 0.0, -5.0 - index), req.orientation)
        if req.at is not None:
            self.move_object(name, (req.at[0], req.at[1], self._rest_height(name)))
        else:
            self.auto_obstacle_xy(name, clear_robot=req.clear_robot)
        return name

    def add_obstacle(self, spec: str | ObstacleRequest, at: tuple[float, float] | None = None) -> str:
        """Add an obstacle mid-episode (by category or mesh path); returns its name."""
        req = spec if isinstance(spec, ObstacleRequest) else ObstacleRequest.parse(spec, at)
        return self._add_obstacle(req, len(self.names_by_role("obstacle")))

    def _apply_perturbation(self, pert: Perturbation) -> None:
        first = self.task.target_names(self)[0]
        base = self._get(first).spec
        used = {o.spec.color for o in self.objects.values() if o.spec.category == base.category}
        colors = [c for c in COLORS if c not in used]
        for i in range(pert.similar):
            name = self.unique_name(base.category)
            spec = dataclasses.replace(base, name=name, color=colors[i % len(colors)])
            self._place_random(spec, "distractor")
        for i in range(pert.clutter):
            cat = DISTRACTOR_CATEGORIES[int(self.rng.integers(len(DISTRACTOR_CATEGORIES)))]
            spec = lib.ObjectSpec(name=self.unique_name(cat), category=cat, color=str(self.rng.choice(list(COLORS))))
            self._place_random(spec, "distractor")

    def _place_random(self, spec: "lib.ObjectSpec", role: str) -> None:
        self.add_object(spec, (0.0, 0.0, -3.0), role=role)
        xy = self.free_xy(self.footprint_radius(spec.name))
        if xy is None:  # table full: skip this one rather than overlap
            self.remove_object(spec.name)
            return
        yaw = float(self.rng.uniform(-math.pi, math.pi))
        self.move_object(spec.name, (xy[0], xy[1], self._rest_height(spec.name)), p.getQuaternionFromEuler((0, 0, yaw)))

    def _rest_height(self, name: str) -> float:
        """z of the local origin that puts the object's lowest point 1 mm above the table."""
        lo, _ = p.getAABB(self._get(name).body, physicsClientId=self.cid)
        return float(self.object_position(name)[2] - lo[2] + 0.001)

    # Reset / step ---------------------------------------------------------------------------

    def reset(
        self,
        seed: int = 0,
        *,
        perturb: Perturbation | str | None = None,
        obstacles: Iterable[ObstacleRequest | str] = (),
    ) -> Observation:
        """A new scene from ``seed``: same seed and options -> same scene and observations."""
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.perturbation = perturb if isinstance(perturb, Perturbation) else Perturbation.named(perturb)
        self.obstacle_requests = [o if isinstance(o, ObstacleRequest) else ObstacleRequest.parse(o) for o in obstacles]
        self.rng = np.random.default_rng(self.seed)
        self._build_world()
        self.task.variation = self.task.sample_variation(np.random.default_rng(self.seed))
        self.task.variation["instance"] = self.perturbation.instance
        self.task.build(self)
        self._apply_perturbation(self.perturbation)
        for i, req in enumerate(self.obstacle_requests):
            self._add_obstacle(req, i)
        self._settle()
        self.task.reset_measurements()
        self.instruction = self.task.instruction(self)
        self.step_count = 0
        self._commanded = (self.robot.tcp_pose()[0], self.robot.tcp_pose()[1], 0.0)
        self._ik_bad_steps = 0
        self._collisions = 0
        self._part_collisions = dict.fromkeys(COLLISION_PARTS, 0)
        self._phase_collisions = dict.fromkeys(COLLISION_PHASES, 0)
        self._held = False  # something was held since reset
        self.lost_contents = []
        return self.observe()

    def _settle(self, steps: int = 60) -> None:
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.cid)

    def step(self, action: np.ndarray) -> tuple[Observation, StepInfo]:
        """Apply one control action (Da,) = position (3), rotation 6-D (6), gripper (1)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have {ACTION_DIM} values (position 3, rotation 6-D 6, gripper 1), got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action holds NaN or infinity: {a.tolist()}")
        first, second = a[3:6], a[6:9]
        if np.linalg.norm(first) < 1e-6 or np.linalg.norm(np.cross(first, second)) < 1e-6 * max(np.linalg.norm(second), 1e-6):
            raise ValueError("action's rotation (values 3-8, the 6-D rotation: the first two columns of the rotation "
                             f"matrix) needs two non-zero, non-parallel columns, got {a[3:9].tolist()}; "
                             "sim.rotations.quat_to_rot6d makes one from a quaternion")
        target = np.clip(a[:3], WORKSPACE_LOW, WORKSPACE_HIGH)
        clipped = bool(np.any(target != a[:3]))
        quat = rot6d_to_quat(a[3:9])
        robot = self.robot
        self._commanded = (target.copy(), np.asarray(quat, float), float(a[9]))
        joints, residual = robot.solve_ik(target, quat)
        robot.command_joints(joints)
        close = a[9] >= 0.5
        if close != robot.gripper_closed:
            robot.command_gripper(close)
        graspable = [o.body for o in self.objects.values() if o.role != "content" and not o.spec.static]
        collided: set[str] = set()
        parts: set[str] = set()
        clearance = math.inf
        t_physics = time.perf_counter()
        for s in range(self.substeps):
            p.stepSimulation(physicsClientId=self.cid)
            if robot.gripper_closed and robot.grasp_constraint is None:
                robot.try_attach(graspable)
            self.task.on_substep(self)
            if s % 4 == 3 or s == self.substeps - 1:  # every 1/60 s
                hit, touching = self._obstacle_contacts()
                collided |= hit
                parts |= touching
                clearance = min(clearance, self.min_clearance())
        self.step_count += 1
        reached = robot.tcp_pose()[0]
        error = float(np.linalg.norm(reached - target))
        self._ik_bad_steps = self._ik_bad_steps + 1 if residual > IK_DIVERGED else 0
        reason = self._instability()
        if reason is None and self._ik_bad_steps >= IK_PATIENCE:
            reason = (f"IK cannot reach the commanded poses (residual {residual:.2f} m for "
                      f"{IK_PATIENCE} steps): targets out of the arm's reach or joint limits")
        success = bool(self.task.success(self))
        holding = robot.grasp_constraint is not None
        self._held = self._held or holding
        if collided:
            self._collisions += 1
            self._phase_collisions["carry" if holding else "after" if self._held else "reach"] += 1
        for part in parts:
            self._part_collisions[part] += 1
        info = StepInfo(
            success=success,
            collision=bool(collided),
            colliding_obstacles=sorted(collided),
            colliding_parts=[c for c in COLLISION_PARTS if c in parts],
            min_clearance=clearance,
            clipped=clipped,
            target_error=error,
            done=success or reason is not None or self.step_count >= self.max_steps,
            reason=reason,
        )
        t_render = time.perf_counter()
        obs = self.observe()
        done_at = time.perf_counter()
        # Wall seconds of this step's physics (substeps, contacts) and of its observation (render, clouds).
        self.last_step_seconds = (t_render - t_physics, done_at - t_render)
        return obs, info

    def _instability(self) -> str | None:
        for name, o in self.objects.items():
            if o.spec.static:
                continue
            pos = self.object_position(name)
            if not np.all(np.isfinite(pos)):
                return f"the simulation became unstable ({name} has a non-finite pose)"
            if name in self.lost_contents:
                continue
            if np.any(pos < ARENA_LOW) or np.any(pos > ARENA_HIGH):
                if o.role == "content":
                    self._park_lost(name)
                    continue
                return f"{name} left the table"
        if not np.all(np.isfinite(self.robot.joint_positions())):
            return "the simulation became unstable (non-finite joint state)"
        return None

    def _park_lost(self, name: str) -> None:
        """A content object off the table: out of the way and static for the rest of the episode."""
        body = self.objects[name].body
        x, y, _ = self.object_position(name)
        p.resetBasePositionAndOrientation(body, (float(x), float(y), LOST_PARK_Z), (0, 0, 0, 1), physicsClientId=self.cid)
        p.changeDynamics(body, -1, mass=0.0, physicsClientId=self.cid)
        self.lost_contents.append(name)

    # Collision accounting ------------------------------------------------------------------------

    def _moving_bodies(self) -> list[int]:
        bodies = [self.robot.body]
        if self.robot.grasped_body is not None:
            bodies.append(self.robot.grasped_body)
        return bodies

    def _obstacle_contacts(self) -> tuple[set[str], set[str]]:
        """The obstacles touched now, and which of COLLISION_PARTS touched them."""
        hit, parts = set(), set()
        grasped = self.robot.grasped_body
        for name in self.names_by_role("obstacle"):
            ob = self.objects[name].body
            for b in self._moving_bodies():
                if b == ob:
                    continue
                contacts = p.getContactPoints(b, ob, physicsClientId=self.cid)
                if not contacts:
                    continue
                hit.add(name)
                if b == grasped:
                    parts.add("grasped")
                else:  # contact[3]: the robot's link (-1 the fixed base, 0 .. 7 the arm, the hand and fingers after)
                    parts.update("base" if c[3] < 0 else "gripper" if c[3] >= HAND_LINK else "arm" for c in contacts)
        return hit, parts

    def min_clearance(self, max_distance: float = 1.0) -> float:
        """Metres between the robot (or the grasped object) and the nearest obstacle."""
        best = math.inf
        for name in self.names_by_role("obstacle"):
            ob = self.objects[name].body
            for b in self._moving_bodies():
                if b == ob:
                    continue
                pts = p.getClosestPoints(b, ob, max_distance, physicsClientId=self.cid)
                if pts:
                    best = min(best, min(c[8] for c in pts))
        return max(best, 0.0) if best != math.inf else math.inf

    @property
    def collision_steps(self) -> int:
        """Control steps since reset during which an obstacle was touched."""
        return self._collisions

    @property
    def collision_parts(self) -> dict[str, int]:
        """Per part of COLLISION_PARTS, the control steps since reset in which it touched an obstacle."""
        return dict(self._part_collisions)

    @property
    def collision_phases(self) -> dict[str, int]:
        """Per phase of COLLISION_PHASES, the control steps since reset in which an obstacle was touched."""
        return dict(self._phase_collisions)

    # Observation ------------------------------------------------------------------------------------

    def observe(self, *, camera: Camera | None = None, n_points: int | None = None) -> Observation:
        """The observation now; ``camera``/``n_points`` override the env's (re-rendering)."""
        camera = camera or self.camera
        n = n_points or self.n_points
        state = self.robot.state()
        obs = Observation(step=self.step_count, time=self.step_count * self.dt, robot=state,
                          points=np.zeros((n, 3), np.float32), points_count=0, camera=camera)
        if not self.render_enabled:
            return obs
        rgb, depth, seg = camera.render(self.cid, rng=self.rng)
        obs.rgb, obs.depth, obs.segmentation = rgb, depth, seg
        targets = self.task.target_names(self)
        union: list[np.ndarray] = []
        for name, o in self.objects.items():
            if o.role not in ("target", "obstacle"):
                continue
            pts = segment_points(depth, seg, camera.backproject, [o.body])
            if len(pts) == 0 and name in self._last_clouds:
                pts_kept, count = self._last_clouds[name], 0  # occluded: keep the last cloud
                sampled = farthest_point_sample(pts_kept, n)[0]
            else:
                sampled, count = farthest_point_sample(pts, n)
                if count:
                    self._last_clouds[name] = pts
            obs.object_points[name], obs.object_counts[name] = sampled, count
            if name in targets:
                union.append(pts if len(pts) else self._last_clouds.get(name, np.zeros((0, 3), np.float32)))
        if union:
            obs.points, obs.points_count = farthest_point_sample(np.concatenate(union), n)
            if sum(obs.object_counts.get(t, 0) for t in targets) == 0:
                obs.points_count = 0
        # Guidance needs every obstacle, also one the arm hides now: its last visible cloud.
        obstacle = [self._last_clouds[nm] for nm in self.names_by_role("obstacle") if nm in self._last_clouds]
        obs.obstacle_points = np.concatenate(obstacle).astype(np.float32) if obstacle else np.zeros((0, 3), np.float32)
        if self.scene_cloud_enabled:
            obs.scene_points = scene_points(depth, seg, camera.backproject, self.n_scene_points)
        return obs

    # Raw state (replay and re-rendering) --------------------------------------------------------

    def _bodies_in_order(self) -> list[int]:
        return [o.body for o in self.objects.values()]

    def get_state(self) -> np.ndarray:
        """A fixed-length vector for this scene: robot joints (q, dq), gripper flag and
        grasp, then per object base pose (7), velocities (6) and its joints (q, dq)."""
        r = self.robot
        grasped = -1
        for i, o in enumerate(self.objects.values()):
            if o.body == r.grasped_body:
                grasped = i
        parts = [r.joint_positions(), r.joint_velocities(), [float(r.gripper_closed), float(grasped)]]
        parts.append(np.concatenate(self._commanded[:2]))
        for body in self._bodies_in_order():
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.cid)
            parts += [pos, orn, lin, ang]
            nj = p.getNumJoints(body, physicsClientId=self.cid)
            if nj:
                js = p.getJointStates(body, list(range(nj)), physicsClientId=self.cid)
                parts += [[s[0] for s in js], [s[1] for s in js]]
        return np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in parts])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a vector from :meth:`get_state` of the same scene."""
        state = np.asarray(state, dtype=np.float64)
        expected = len(self.get_state())
        if state.shape != (expected,):
            raise ValueError(f"state vector has {state.size} values; this scene's has {expected}")
        r = self.robot
        r.release()
        q, dq = state[0:9], state[9:18]
        closed_flag, grasped = bool(state[18] > 0.5), int(state[19])
        self._commanded = (state[20:23].copy(), state[23:27].copy(), 0.0)
        i = 27
        for body in self._bodies_in_order():
            pos, orn, lin, ang = state[i:i + 3], state[i + 3:i + 7], state[i + 7:i + 10], state[i + 10:i + 13]
            i += 13
            p.resetBasePositionAndOrientation(body, pos.tolist(), orn.tolist(), physicsClientId=self.cid)
            p.resetBaseVelocity(body, lin.tolist(), ang.tolist(), physicsClientId=self.cid)
            nj = p.getNumJoints(body, physicsClientId=self.cid)
            for j in range(nj):
                p.resetJointState(body, j, state[i + j], state[i + nj + j], physicsClientId=self.cid)
            i += 2 * nj
        for j, (v, dv) in enumerate(zip(q, dq)):
            joint = (0, 1, 2, 3, 4, 5, 6, 9, 10)[j]
            p.resetJointState(r.body, joint, float(v), float(dv), physicsClientId=self.cid)
        r.command_joints(q[:7])
        r.command_gripper(closed_flag)
        if grasped >= 0:
            body = self._bodies_in_order()[grasped]
            r.gripper_closed = True
            r.try_attach([body]) or self._force_attach(body)

    def _force_attach(self, body: int) -> None:
        r = self.robot
        hand_pos, hand_orn = p.getLinkState(r.body, 8, physicsClientId=self.cid)[4:6]
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        inv_pos, inv_orn = p.invertTransform(hand_pos, hand_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        r.grasp_constraint = p.createConstraint(r.body, 8, body, -1, p.JOINT_FIXED, (0, 0, 0), rel_pos, (0, 0, 0), rel_orn, physicsClientId=self.cid)
        p.changeConstraint(r.grasp_constraint, maxForce=300.0, physicsClientId=self.cid)
        r.grasped_body = body

    def scene_description(self) -> dict[str, Any]:
        """JSON-able description that rebuilds this scene with :meth:`reset_from_scene`."""
        return {
            "task": self.task.name,
            "seed": self.seed,
            "perturbation": self.perturbation.to_dict(),
            "obstacles": [o.to_dict() for o in self.obstacle_requests],
            "variation": self.task.variation,
            "objects": [
                {"spec": o.spec.to_dict(), "role": o.role,
                 "pose": [*self.object_pose(n)[0].tolist(), *self.object_pose(n)[1].tolist()]}
                for n, o in self.objects.items()
            ],
            "camera": self.camera.calibration(),
            "control_hz": self.control_hz,
            "instruction": self.instruction,
        }

    def reset_from_scene(self, description: dict[str, Any]) -> Observation:
        """Rebuild a stored scene exactly: same objects, same poses, same instruction."""
        if description.get("task") != self.task.name:
            raise ValueError(f"scene is for task {description.get('task')!r}, this env runs {self.task.name!r}")
        obs = self.reset(
            int(description["seed"]),
            perturb=Perturbation(**description.get("perturbation", {})),
            obstacles=[ObstacleRequest(**o) for o in description.get("obstacles", [])],
        )
        stored = {o["spec"]["name"] for o in description["objects"]}
        for name in list(self.objects):  # scene edits made after reset: mirror them
            if name not in stored:
                self.remove_object(name)
        for o in description["objects"]:
            spec = lib.ObjectSpec.from_dict(o["spec"])
            pose = o["pose"]
            if spec.name not in self.objects:
                self.add_object(spec, pose[:3], pose[3:], role=o["role"])
            else:
                self.move_object(spec.name, pose[:3], pose[3:])
        self.instruction = description.get("instruction", self.instruction)
        return self.observe()

    # Expert -------------------------------------------------------------------------------------

    def make_expert(self, *, style: "str | ExpertStyle | None" = None,
                    detour: tuple[str, str] | tuple[str, str, float] | None = None) -> WaypointFollower:
        """The task's scripted expert as 10 Hz actions, read from the scene as it is now.

        ``style`` (``sim.experts.STYLES``) varies its waypoints, seeded by the scene's seed;
        ``detour`` = (obstacle name, side[, margin]) carries the held object around that obstacle.
        """
        stream = self.task.expert(self)
        if style is not None:
            stream = expert_style(style).waypoints(stream, style_rng(self.seed or 0))
        if detour is not None:
            stream = detour_waypoints(self, stream, *detour)
        return WaypointFollower(self, stream)

    def close(self) -> None:
        if self.cid is not None and p.isConnected(self.cid):
            p.disconnect(self.cid)
        self.cid = None

    def __enter__(self) -> "Env":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
