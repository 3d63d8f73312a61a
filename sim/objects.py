"""The object library of the workcell: specs, procedural meshes, keypoints, pybullet bodies.

An :class:`ObjectSpec` names one object (``name``, a ``category`` and a ``color`` from
:mod:`sim.vocabulary`, size parameters, mass, static or dynamic, or a mesh file) and
round-trips through JSON (``to_dict`` / ``from_dict``), so an episode's scene can be
stored and rebuilt exactly. :func:`object_mesh` gives its trimesh (for the browser),
:func:`keypoints` the points a scripted expert aims at, :func:`spawn` the pybullet body.

Local frame (every category): origin at the bottom centre of the object's main body, z up,
metres; put an object on the table top (z = 0 in the world) by spawning it at z = 0.
Handles of pans and mugs and a kettle's spout point along local +x; a drawer cabinet's
front and handle face local -x (an unrotated cabinet faces the robot); its drawer opens
along local -x (joint position 0 closed, positive open), a button's cap moves along -z
(0 released, positive pressed). Mesh files are recentred so that the bottom centre of
their bounding box is the origin, and are taken to be in metres.

Concave dynamic objects (bowl, pan, mug, cup, bin, tape, drawer) collide through compound
primitives (a base disc and boxes tiling the wall, built instantly) instead of a convex
hull that would make them solid. Dynamic concave mesh files get a V-HACD convex
decomposition (pybullet's ``p.vhacd``), cached on disk by mesh hash and parameters; static
mesh files collide as exact concave triangle meshes.

pybullet reports a body's base pose at its centre of mass, not at the local origin: use
:meth:`SpawnedObject.pose` and :meth:`SpawnedObject.set_pose`, which speak the local frame.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import pybullet as p
import trimesh
from scipy.spatial.transform import Rotation

from sim._builders import CATEGORY_TABLE
from sim._shapes import LinkGeometry, ObjectGeometry, Primitive, hull_primitive, make_link
from sim.vocabulary import CATEGORIES, COLORS, check_category, check_color

__all__ = [
    "ObjectSpec",
    "SpawnedObject",
    "COLLISION_MODES",
    "MESH_SUFFIXES",
    "cache_dir",
    "geometry",
    "keypoints",
    "object_mesh",
    "parameters",
    "remove",
    "spawn",
]

COLLISION_MODES = ("auto", "primitives", "hull", "vhacd", "concave")
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
MESH_DEFAULT_MASS = 0.3  # kg, for mesh files without a mass
CACHE_ENV = "LAN_O3DP_CACHE"
# V-HACD settings used for decompositions (part of the cache key).
VHACD_PARAMS: dict[str, float] = {"resolution": 100000, "concavity": 0.0025,
                                  "maxNumVerticesPerCH": 64}


def parameters(category: str) -> dict[str, float]:
    """The size parameters of a built-in category and their defaults (metres; degrees for angles)."""
    check_category(category)
    if category not in CATEGORY_TABLE:
        raise ValueError(f"category {category!r} has no procedural builder; give a mesh_path "
                         f"(built-in categories: {', '.join(CATEGORY_TABLE)})")
    return dict(CATEGORY_TABLE[category].defaults)


# ---------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class ObjectSpec:
    """One object of a scene, as data (JSON-able through ``to_dict``/``from_dict``).

    Attributes:
        name: Unique in its scene (``bowl``, ``bottle_2``).
        category: One of :data:`sim.vocabulary.CATEGORIES`.
        color: A colour name of :data:`sim.vocabulary.COLORS`.
        size: Overrides of the category's size parameters (see :func:`parameters`),
            metres (laptop ``open_angle`` in degrees); missing ones take defaults.
        scale: Multiplies every length (mesh files too); default mass scales with its cube.
        mass: kg; ``None`` takes the category's default.
        static: Fixed in the world (pybullet mass 0); ``None`` takes the category's default
            (drawer cabinet, button and table are static, everything else dynamic) and is
            replaced by that bool on construction, so ``spec.static`` is always a bool.
        mesh_path: An OBJ/STL/PLY/OFF/glTF file to load instead of a procedural mesh; the
            category (``"mesh"`` or a real one) labels it.
        collision: ``auto`` (primitives for built-ins; for mesh files: concave when static,
            hull when convex, V-HACD otherwise), ``primitives``, ``hull``, ``vhacd`` or
            ``concave`` (static only).
    """

    name: str
    category: str
    color: str = "gray"
    size: Mapping[str, float] = field(default_factory=dict, hash=False)
    scale: float = 1.0
    mass: float | None = None
    static: bool | None = None
    mesh_path: str | None = None
    collision: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"object name must be a non-empty string, got {self.name!r}")
        check_category(self.category)
        check_color(self.color)
        _check_positive("scale", self.scale, "a positive factor")
        if self.mass is not None:
            _check_positive("mass", self.mass, "a positive number of kg (use static=True for a fixed object)")
        if self.static is not None and not isinstance(self.static, bool):
            raise ValueError(f"static must be true, false or null, got {self.static!r}")
        if self.collision not in COLLISION_MODES:
            raise ValueError(f"unknown collision mode {self.collision!r}; modes: {', '.join(COLLISION_MODES)}")
        if not isinstance(self.size, Mapping):
            raise ValueError(f"{self.name}: size must be a mapping of parameter -> value, got {self.size!r}")
        if self.mesh_path is not None:
            _check_mesh_path(self.mesh_path)
            if self.size:
                raise ValueError(f"{self.name}: a mesh file takes no size parameters (got "
                                 f"{sorted(self.size)}); use scale")
            if self.collision == "primitives":
                raise ValueError(f"{self.name}: a mesh file has no primitives; collision modes "
                                 "for meshes: auto, hull, vhacd, concave")
        else:
            if self.category not in CATEGORY_TABLE:
                raise ValueError(f"{self.name}: category {self.category!r} needs a mesh_path "
                                 f"(procedural categories: {', '.join(CATEGORY_TABLE)})")
            allowed = CATEGORY_TABLE[self.category].defaults
            for key, value in self.size.items():
                if key not in allowed:
                    raise ValueError(f"{self.name}: unknown {self.category} size parameter "
                                     f"{key!r}; parameters: {', '.join(allowed)}")
                _check_positive(f"{self.category} size {key!r}", value, "a positive number")
        if self.collision == "concave" and not self.is_static:
            raise ValueError(f"{self.name}: collision='concave' needs static=True (pybullet "
                             "collides concave triangle meshes only on static bodies); use 'vhacd'")
        if self.static is None:  # resolve the category default once (``spec.static`` is a bool)
            default = self.mesh_path is None and CATEGORY_TABLE[self.category].static
            object.__setattr__(self, "static", default)
        geometry(self)  # builds (cached) so inconsistent sizes fail here, with the builder's message

    # Derived values.
    @property
    def dims(self) -> dict[str, float]:
        """Every size parameter, defaults filled in and ``scale`` applied (metres)."""
        if self.mesh_path is not None:
            return {}
        cat = CATEGORY_TABLE[self.category]
        merged = {**cat.defaults, **{k: float(v) for k, v in self.size.items()}}
        return {k: v if k in cat.angles else v * self.scale for k, v in merged.items()}

    @property
    def mass_kg(self) -> float:
        """The mass in kg (given, or the category's default times ``scale**3``)."""
        if self.mass is not None:
            return float(self.mass)
        base = MESH_DEFAULT_MASS if self.mesh_path is not None else CATEGORY_TABLE[self.category].mass
        return base * self.scale ** 3

    @property
    def is_static(self) -> bool:
        """Whether the body is fixed (``static`` resolved; kept for readability)."""
        if self.static is not None:
            return bool(self.static)
        return self.mesh_path is None and CATEGORY_TABLE[self.category].static

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return COLORS[self.color]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict with every value resolved, so defaults changing later cannot alter a stored scene."""
        size = {}
        if self.mesh_path is None:
            cat = CATEGORY_TABLE[self.category]
            size = {**cat.defaults, **{k: float(v) for k, v in self.size.items()}}
        return {"name": self.name, "category": self.category, "color": self.color,
                "size": size, "scale": float(self.scale), "mass": self.mass_kg,
                "static": self.is_static, "mesh_path": self.mesh_path,
                "collision": self.collision}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ObjectSpec":
        """Rebuild a spec from :meth:`to_dict` output (or a hand-written subset of it)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"an object spec must be a JSON object, got {type(data).__name__}")
        known = {"name", "category", "color", "size", "scale", "mass", "static", "mesh_path",
                 "collision"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown object spec keys {sorted(unknown)}; keys: {', '.join(sorted(known))}")
        for key in ("name", "category"):
            if key not in data:
                raise ValueError(f"object spec is missing {key!r}; got keys {sorted(data)}")
        kwargs = dict(data)
        kwargs["size"] = dict(kwargs.get("size") or {})
        if kwargs.get("mesh_path") is not None:
            kwargs["size"] = {}
        return cls(**kwargs)


def _check_positive(what: str, value: Any, allowed: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} must be {allowed}, got {value!r}")


def _check_mesh_path(path: str) -> None:
    if not isinstance(path, str) or not path:
        raise ValueError(f"mesh_path must be a file path, got {path!r}")
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"mesh file {path!r} has an unsupported type {suffix!r}; "
                         f"supported: {', '.join(MESH_SUFFIXES)}")
    if not Path(path).is_file():
        raise ValueError(f"mesh file {path!r} does not exist (an OBJ or STL file in metres is expected)")


# ---------------------------------------------------------------------------- geometry


def _geometry_key(spec: ObjectSpec) -> str:
    stamp = None
    if spec.mesh_path is not None:
        st = os.stat(spec.mesh_path)
        stamp = [os.path.abspath(spec.mesh_path), st.st_mtime_ns, st.st_size]
    return json.dumps([spec.category, sorted(spec.dims.items()), spec.mass_kg, spec.scale,
                       stamp, spec.collision, spec.is_static])


def geometry(spec: ObjectSpec) -> ObjectGeometry:
    """The built geometry of ``spec`` (links, collision primitives, mass, keypoints).

    Cached per geometry; treat the result as read-only (copy meshes before editing).
    """
    return _build(_geometry_key(spec), spec.category, spec.mesh_path, spec.collision,
                  spec.is_static, spec.scale, spec.mass_kg, tuple(sorted(spec.dims.items())))


@functools.lru_cache(maxsize=256)
def _build(key: str, category: str, mesh_path: str | None, collision: str, static: bool,
           scale: float, mass: float, dims: tuple[tuple[str, float], ...]) -> ObjectGeometry:
    if mesh_path is not None:
        return _mesh_file_geometry(mesh_path, scale, mass, collision, static)
    geo = CATEGORY_TABLE[category].build(dict(dims), mass)
    if collision in ("hull", "vhacd"):
        link = geo.base
        prim = (hull_primitive(link.visual) if collision == "hull"
                else Primitive("mesh", np.eye(4), mesh=link.visual, decompose=True))
        geo.base = LinkGeometry(link.visual, [prim], link.mass, link.com, link.inertia)
    elif collision == "concave":
        link = geo.base
        geo.base = LinkGeometry(link.visual, [Primitive("mesh", np.eye(4), mesh=link.visual,
                                                        concave=True)],
                                link.mass, link.com, link.inertia)
    return geo


def _load_mesh_file(path: str) -> trimesh.Trimesh:
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types for broken files
        raise ValueError(f"mesh file {path!r} could not be read as a mesh: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"mesh file {path!r} holds no triangles")
    return loaded


def _mesh_file_geometry(path: str, scale: float, mass: float, collision: str,
                        static: bool) -> ObjectGeometry:
    mesh = _load_mesh_file(path).copy()
    mesh.apply_scale(scale)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    if collision == "auto":
        collision = "concave" if static else ("hull" if mesh.is_convex else "vhacd")
    if collision == "hull":
        prim = hull_primitive(mesh)
    elif collision == "concave":
        prim = Primitive("mesh", np.eye(4), mesh=mesh, concave=True)
    else:
        prim = Primitive("mesh", np.eye(4), mesh=mesh, decompose=True)
    ext = mesh.extents
    kps = {"center": (None, np.array([0.0, 0.0, ext[2] / 2])),
           "top": (None, np.array([0.0, 0.0, ext[2]]))}
    return ObjectGeometry(make_link(None, mass, visual=mesh, collision=[prim]), keypoints=kps)


def object_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """The visual mesh of ``spec`` in its local frame (jointed parts at position 0), a copy."""
    geo = geometry(spec)
    meshes = [geo.base.visual.copy()]
    for link in geo.links:
        meshes.append(link.geometry.visual.copy().apply_translation(link.origin))
    return meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)


def keypoints(spec: ObjectSpec) -> dict[str, np.ndarray]:
    """Named points (local frame, jointed parts at position 0) that scripted experts aim at.

    Every object has ``center`` (a grasp or reference point in the body) and ``top`` (top
    centre). Others by category: vessels ``inner_bottom`` (floor inside) and ``rim`` (top
    of the wall at local +x, mid-thickness: a side grasp of the wall); pan ``handle``
    (grasp point 60% along it) and ``handle_end``; mug ``handle`` (its grip bar); bottle
    ``body``, ``neck``, ``bottom``; kettle ``spout_tip``, ``handle``; laptop ``lid_top``,
    ``front``; brush ``handle`` (grasp point), ``handle_end``, ``head`` (top of the head),
    ``bristles`` (bottom of the bristles); tape ``rim``; drawer ``handle`` (centre of the
    bar) and ``interior`` (the drawer's floor centre), both moving with the drawer (see
    :meth:`SpawnedObject.keypoints_world`); button ``top`` (cap top, moves when pressed).
    """
    geo = geometry(spec)
    out = {}
    for name, (link, pos) in geo.keypoints.items():
        origin = np.zeros(3) if link is None else geo.link(link).origin
        out[name] = origin + pos
    return out


# ---------------------------------------------------------------------------- disk cache


def cache_dir() -> Path:
    """Where generated OBJ files and V-HACD decompositions live (``$LAN_O3DP_CACHE``)."""
    root = os.environ.get(CACHE_ENV)
    path = Path(root) if root else Path.home() / ".cache" / "lan-o3dp" / "objects"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / "lan-o3dp-objects"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _mesh_hash(mesh: trimesh.Trimesh, extra: str = "") -> str:
    h = hashlib.sha1()
    h.update(np.round(np.asarray(mesh.vertices, dtype=np.float64), 7).astype(np.float32).tobytes())
    h.update(np.asarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(extra.encode())
    return h.hexdigest()[:20]


def _write_atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _obj_file(mesh: trimesh.Trimesh, *, smooth: bool = False) -> str:
    """Write ``mesh`` to a cached OBJ (named by its hash) and return the path."""
    path = cache_dir() / "meshes" / f"{_mesh_hash(mesh, 'smooth' if smooth else '')}.obj"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        out = mesh.smooth_shaded if smooth else mesh
        _write_atomic(path, lambda tmp: out.export(tmp, file_type="obj", include_normals=smooth,
                                                   include_texture=False))
    return str(path)


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout (V-HACD prints its progress there)."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(fd, 1)
            os.close(fd)


def _read_obj_objects(path: Path) -> list[trimesh.Trimesh]:
    """The ``o`` objects of an OBJ file as separate meshes (trimesh merges V-HACD's output)."""
    vertices: list[list[float]] = []
    objects: list[list[list[int]]] = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("o "):
            objects.append([])
        elif line.startswith("v "):
            vertices.append([float(v) for v in line.split()[1:4]])
        elif line.startswith("f "):
            if not objects:
                objects.append([])
            objects[-1].append([int(v.split("/")[0]) - 1 for v in line.split()[1:4]])
    verts = np.asarray(vertices, dtype=float)
    return [trimesh.Trimesh(verts, np.asarray(faces), process=True) for faces in objects if faces]


def decompose(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """V-HACD convex parts of ``mesh`` (cached on disk by mesh hash and :data:`VHACD_PARAMS`)."""
    key = _mesh_hash(mesh, json.dumps(VHACD_PARAMS, sort_keys=True))
    out = cache_dir() / "vhacd" / f"{key}.obj"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        src = _obj_file(mesh)
        with tempfile.TemporaryDirectory() as tmp:
            res = os.path.join(tmp, "out.obj")
            with _quiet_stdout():
                p.vhacd(src, res, os.path.join(tmp, "log.txt"), **VHACD_PARAMS)
            if not os.path.exists(res):
                raise ValueError("V-HACD produced no decomposition; try collision='hull'")
            _write_atomic(out, lambda t: os.replace(res, t))
    parts = [m for m in _read_obj_objects(out) if len(m.faces) >= 4]
    if not parts:
        raise ValueError("V-HACD decomposition is empty; try collision='hull'")
    return parts


# ---------------------------------------------------------------------------- pybullet


def _quat_xyzw(matrix: np.ndarray) -> list[float]:
    return Rotation.from_matrix(matrix[:3, :3]).as_quat().tolist()


# pybullet's createCollisionShapeArray holds at most 16 children (MAX_COMPOUND_COLLISION_SHAPES);
# larger compounds go through one OBJ file with a convex object per part, which pybullet
# loads as a compound of convex hulls without that limit.
_MAX_ARRAY_SHAPES = 16


# pybullet pads convex-hull shapes by a collision margin (measured: a hull bottle rests
# 0.99 mm above the ground plane; native boxes and cylinders rest at 0). Solid hulls are
# inset by it so that they touch where their meshes do; compound walls (over 16 parts,
# written as hulls) keep the padding, so vessels stand 1 mm high.
_HULL_MARGIN = 0.001


def _inset(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` scaled about its bounding-box centre so each side moves in by the margin."""
    lo, hi = mesh.bounds
    ext = hi - lo
    factor = np.where(ext > 4 * _HULL_MARGIN, (ext - 2 * _HULL_MARGIN) / np.maximum(ext, 1e-12), 1.0)
    centre = (lo + hi) / 2
    return trimesh.Trimesh((mesh.vertices - centre) * factor + centre, mesh.faces, process=False)


def _compound_obj(prims: Sequence[Primitive], offset: np.ndarray) -> str:
    """Write ``prims`` (shifted by ``offset``) as a multi-object OBJ of convex parts."""
    parts: list[trimesh.Trimesh] = []
    for prim in prims:
        if prim.decompose:
            parts.extend(_inset(part) for part in decompose(prim.mesh))
        else:
            # Thin walls keep the margin's padding: insetting a 6 mm wall to 4 mm lets 4 mm
            # balls dropped from 0.2 m tunnel through a bowl's floor at 240 Hz (measured).
            parts.append(prim.to_trimesh())
    lines, base = [], 1
    for i, part in enumerate(parts):
        lines.append(f"o part{i}")
        lines.extend(f"v {x + offset[0]:.7f} {y + offset[1]:.7f} {z + offset[2]:.7f}"
                     for x, y, z in part.vertices)
        lines.extend(f"f {a + base} {b + base} {c + base}" for a, b, c in part.faces)
        base += len(part.vertices)
    text = "\n".join(lines) + "\n"
    path = cache_dir() / "meshes" / f"compound_{hashlib.sha1(text.encode()).hexdigest()[:20]}.obj"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(path, lambda tmp: Path(tmp).write_text(text))
    return str(path)


def _collision_shape(client: int, prims: Sequence[Primitive], offset: np.ndarray) -> int:
    """One pybullet collision shape (compound when several) for ``prims``, shifted by ``offset``."""
    if any(prim.concave for prim in prims):
        if len(prims) != 1:
            raise ValueError("a concave mesh cannot be part of a compound collision shape")
        return p.createCollisionShape(p.GEOM_MESH, fileName=_obj_file(prims[0].mesh),
                                      flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                                      collisionFramePosition=offset.tolist(),
                                      physicsClientId=client)
    if len(prims) > _MAX_ARRAY_SHAPES or any(prim.decompose for prim in prims):
        return p.createCollisionShape(p.GEOM_MESH, fileName=_compound_obj(prims, offset),
                                      physicsClientId=client)
    entries: list[dict[str, Any]] = []
    for prim in prims:
        base = {"position": (prim.transform[:3, 3] + offset).tolist(),
                "orientation": _quat_xyzw(prim.transform)}
        if prim.kind == "box":
            entries.append({**base, "shapeType": p.GEOM_BOX, "halfExtents": list(prim.half_extents)})
        elif prim.kind == "sphere":
            entries.append({**base, "shapeType": p.GEOM_SPHERE, "radius": prim.radius})
        elif prim.kind in ("cylinder", "capsule"):
            kind = p.GEOM_CYLINDER if prim.kind == "cylinder" else p.GEOM_CAPSULE
            entries.append({**base, "shapeType": kind, "radius": prim.radius, "length": prim.length})
        else:
            entries.append({**base, "shapeType": p.GEOM_MESH,
                            "fileName": _obj_file(_inset(prim.mesh.convex_hull))})
    if len(entries) == 1:
        e = entries[0]
        kwargs = {k: e[k] for k in ("halfExtents", "radius", "fileName") if k in e}
        if "length" in e:
            kwargs["height"] = e["length"]
        return p.createCollisionShape(e["shapeType"], collisionFramePosition=e["position"],
                                      collisionFrameOrientation=e["orientation"],
                                      physicsClientId=client, **kwargs)
    return p.createCollisionShapeArray(
        shapeTypes=[e["shapeType"] for e in entries],
        radii=[e.get("radius", 0.0) for e in entries],
        halfExtents=[e.get("halfExtents", [0.0, 0.0, 0.0]) for e in entries],
        lengths=[e.get("length", 0.0) for e in entries],
        fileNames=[e.get("fileName", "") for e in entries],
        meshScales=[[1.0, 1.0, 1.0]] * len(entries),
        collisionFramePositions=[e["position"] for e in entries],
        collisionFrameOrientations=[e["orientation"] for e in entries],
        physicsClientId=client)


def _visual_shape(client: int, mesh: trimesh.Trimesh, rgba, offset: np.ndarray) -> int:
    return p.createVisualShape(p.GEOM_MESH, fileName=_obj_file(mesh, smooth=True),
                               rgbaColor=list(rgba), visualFramePosition=offset.tolist(),
                               physicsClientId=client)


# Contact friction per category (pybullet multiplies the two bodies' coefficients).
_FRICTION = {"sphere": dict(lateralFriction=0.6, rollingFriction=1e-4, spinningFriction=1e-4)}
_DEFAULT_FRICTION = dict(lateralFriction=1.0)


@dataclass
class SpawnedObject:
    """A spawned object: its pybullet body and how to read it in the object's local frame.

    ``com`` is the base's centre of mass in the local frame; pybullet's base pose is the
    pose of that point, so use :meth:`pose` for the local origin. ``joints`` maps a jointed
    link's name (``"drawer"``, ``"button"``) to its pybullet joint index.
    """

    body_id: int
    spec: ObjectSpec
    com: np.ndarray
    joints: dict[str, int] = field(default_factory=dict)
    link_com: dict[str, np.ndarray] = field(default_factory=dict)
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def drawer_joint(self) -> int | None:
        return self.joints.get("drawer")

    @property
    def button_joint(self) -> int | None:
        return self.joints.get("button")

    def _joint(self, name: str | None) -> int:
        if not self.joints:
            raise ValueError(f"{self.spec.name} ({self.spec.category}) has no joints")
        if name is None:
            if len(self.joints) != 1:
                raise ValueError(f"{self.spec.name} has joints {sorted(self.joints)}; name one")
            return next(iter(self.joints.values()))
        if name not in self.joints:
            raise ValueError(f"{self.spec.name} has no joint {name!r}; joints: {sorted(self.joints)}")
        return self.joints[name]

    def pose(self, client_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quaternion xyzw (4,)) of the local frame's origin in the world."""
        pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=client_id)
        rot = Rotation.from_quat(quat)
        return np.asarray(pos) - rot.apply(self.com), np.asarray(quat)

    def set_pose(self, client_id: int, position, orientation_xyzw=(0, 0, 0, 1)) -> None:
        """Teleport the local frame's origin to ``position`` (velocities are zeroed)."""
        rot = Rotation.from_quat(orientation_xyzw)
        com = np.asarray(position, dtype=float) + rot.apply(self.com)
        p.resetBasePositionAndOrientation(self.body_id, com.tolist(), list(orientation_xyzw),
                                          physicsClientId=client_id)
        p.resetBaseVelocity(self.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=client_id)

    def joint_position(self, client_id: int, name: str | None = None) -> float:
        """Position of the (named) joint: metres open for a drawer, pressed depth for a button."""
        return float(p.getJointState(self.body_id, self._joint(name), physicsClientId=client_id)[0])

    def set_joint_position(self, client_id: int, value: float, name: str | None = None) -> None:
        """Teleport a joint to ``value`` (clipped to its limits), at rest."""
        lo, hi = self.joint_limits(name)
        p.resetJointState(self.body_id, self._joint(name), float(np.clip(value, lo, hi)), 0.0,
                          physicsClientId=client_id)

    def joint_limits(self, name: str | None = None) -> tuple[float, float]:
        """(lower, upper) of the (named) joint. pybullet's getJointInfo does not show
        limits set through changeDynamics, which is how these are set."""
        j = self._joint(name)
        return next(lim for n, lim in self.limits.items() if self.joints[n] == j)

    def is_pressed(self, client_id: int, fraction: float = 0.6) -> bool:
        """Whether the button's cap is down by at least ``fraction`` of its travel."""
        lo, hi = self.joint_limits("button")
        return self.joint_position(client_id, "button") >= lo + fraction * (hi - lo)

    def keypoints_world(self, client_id: int) -> dict[str, np.ndarray]:
        """:func:`keypoints` in the world frame, jointed parts where they are now."""
        geo = geometry(self.spec)
        origin, quat = self.pose(client_id)
        rot = Rotation.from_quat(quat)
        out = {}
        for name, (link, pos) in geo.keypoints.items():
            if link is None:
                out[name] = origin + rot.apply(pos)
            else:
                state = p.getLinkState(self.body_id, self.joints[link], physicsClientId=client_id)
                frame = np.asarray(state[4])  # link frame = the link's centre of mass here
                out[name] = frame + Rotation.from_quat(state[5]).apply(pos - self.link_com[link])
        return out


def spawn(client_id: int, spec: ObjectSpec, position, orientation_xyzw=(0, 0, 0, 1)) -> SpawnedObject:
    """Create the pybullet body of ``spec`` with its local origin at ``position``.

    Args:
        client_id: pybullet physics client.
        spec: What to build.
        position: (3,) world position of the local origin (bottom centre); z = 0 puts it
            on a table top at z = 0.
        orientation_xyzw: world orientation of the local frame.

    Returns:
        The body and its joint indices (drawer, button).
    """
    position = np.asarray(position, dtype=float)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"position must be 3 finite numbers, got {position.tolist()}")
    quat = np.asarray(orientation_xyzw, dtype=float)
    if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-6:
        raise ValueError(f"orientation_xyzw must be a quaternion (x, y, z, w), got {quat.tolist()}")
    quat = quat / np.linalg.norm(quat)
    geo = geometry(spec)
    base = geo.base
    static = spec.is_static
    rgba = spec.rgba
    col = _collision_shape(client_id, base.collision, -base.com)
    vis = _visual_shape(client_id, base.visual, rgba, -base.com)
    links: dict[str, list] = {k: [] for k in (
        "linkMasses", "linkCollisionShapeIndices", "linkVisualShapeIndices", "linkPositions",
        "linkOrientations", "linkInertialFramePositions", "linkInertialFrameOrientations",
        "linkParentIndices", "linkJointTypes", "linkJointAxis")}
    for link in geo.links:
        g = link.geometry
        links["linkMasses"].append(g.mass)
        links["linkCollisionShapeIndices"].append(_collision_shape(client_id, g.collision, -g.com))
        links["linkVisualShapeIndices"].append(_visual_shape(client_id, g.visual, rgba, -g.com))
        links["linkPositions"].append((link.origin + g.com - base.com).tolist())
        links["linkOrientations"].append([0, 0, 0, 1])
        links["linkInertialFramePositions"].append([0, 0, 0])
        links["linkInertialFrameOrientations"].append([0, 0, 0, 1])
        links["linkParentIndices"].append(0)
        links["linkJointTypes"].append(p.JOINT_PRISMATIC)
        links["linkJointAxis"].append(link.axis.tolist())
    body = p.createMultiBody(
        baseMass=0.0 if static else base.mass, baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=(position + Rotation.from_quat(quat).apply(base.com)).tolist(),
        baseOrientation=quat.tolist(), physicsClientId=client_id,
        **(links if geo.links else {}))
    friction = _FRICTION.get(spec.category, _DEFAULT_FRICTION)
    if static:
        p.changeDynamics(body, -1, physicsClientId=client_id, **friction)
    else:
        p.changeDynamics(body, -1, localInertiaDiagonal=base.inertia.tolist(),
                         physicsClientId=client_id, **friction)
    joints, link_com, limits = {}, {}, {}
    for j, link in enumerate(geo.links):
        joints[link.name] = j
        limits[link.name] = (link.lower, link.upper)
        link_com[link.name] = link.geometry.com
        p.changeDynamics(body, j, localInertiaDiagonal=link.geometry.inertia.tolist(),
                         jointLowerLimit=link.lower, jointUpperLimit=link.upper,
                         physicsClientId=client_id, **friction)
        if link.motor == "spring":
            p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=link.lower,
                                    force=link.motor_force, physicsClientId=client_id)
        else:
            p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                    force=link.motor_force, physicsClientId=client_id)
    return SpawnedObject(body, spec, base.com.copy(), joints, link_com, limits)


def remove(client_id: int, spawned: SpawnedObject) -> None:
    """Remove a spawned object's body from the simulation."""
    p.removeBody(spawned.body_id, physicsClientId=client_id)


# Every vocabulary category has a builder or takes a mesh file.
assert set(CATEGORY_TABLE) <= set(CATEGORIES), set(CATEGORY_TABLE) - set(CATEGORIES)
