"""Object specs and their geometry: :class:`ObjectSpec`, :func:`geometry`, :func:`object_mesh`, :func:`keypoints`.

Public through :mod:`sim.objects` (which documents the local-frame conventions).
"""

from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import trimesh

from sim._builders import CATEGORY_TABLE
from sim._shapes import LinkGeometry, ObjectGeometry, Primitive, hull_primitive, make_link
from sim.vocabulary import CATEGORIES, COLORS, check_category, check_color

COLLISION_MODES = ("auto", "primitives", "hull", "vhacd", "concave")
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
MESH_DEFAULT_MASS = 0.3  # kg, for mesh files without a mass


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
    bar), ``interior`` (the drawer's floor centre) and ``interior_front`` (a floor spot
    behind the front panel, uncovered once the drawer is open by 0.12 m), moving with it (see
    :meth:`SpawnedObject.keypoints_world`); button ``top`` (cap top, moves when pressed).
    """
    geo = geometry(spec)
    out = {}
    for name, (link, pos) in geo.keypoints.items():
        origin = np.zeros(3) if link is None else geo.link(link).origin
        out[name] = origin + pos
    return out


# Every vocabulary category has a builder or takes a mesh file.
assert set(CATEGORY_TABLE) <= set(CATEGORIES), set(CATEGORY_TABLE) - set(CATEGORIES)
