"""Geometry records shared by the object builders: collision primitives, links, joints.

A built object is an :class:`ObjectGeometry`: a base :class:`LinkGeometry` (visual trimesh,
collision primitives, mass, centre of mass, inertia) and, for articulated objects (drawer
cabinet, button), child links on prismatic joints. Everything is expressed in the object's
local frame: origin at the bottom centre of the object's bounding box, z up, metres.

Concave objects are described by compound primitives (boxes around a rim, a base plate),
which pybullet collides exactly and instantly; a single convex hull would fill a bowl.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

PRIMITIVE_KINDS = ("box", "cylinder", "sphere", "capsule", "mesh")


@dataclass(frozen=True)
class Primitive:
    """One collision shape in a link frame.

    ``transform`` is the 4×4 pose of the shape in the link frame; cylinders and capsules
    run along the shape's z axis (pybullet's convention). ``mesh`` holds the vertices of a
    convex ``mesh`` shape (pybullet takes its convex hull), or a whole concave mesh when
    ``concave`` (static bodies only), or a mesh to decompose into convex parts when
    ``decompose``.
    """

    kind: str
    transform: np.ndarray
    half_extents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0
    mesh: trimesh.Trimesh | None = None
    concave: bool = False
    decompose: bool = False  # ``mesh`` is collided through its V-HACD convex parts

    def to_trimesh(self) -> trimesh.Trimesh:
        """The shape as a closed trimesh in the link frame (for tests and viewers)."""
        if self.kind == "box":
            m = trimesh.creation.box(extents=2 * np.asarray(self.half_extents))
        elif self.kind == "cylinder":
            m = trimesh.creation.cylinder(radius=self.radius, height=self.length, sections=24)
        elif self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=2, radius=self.radius)
        elif self.kind == "capsule":
            m = trimesh.creation.capsule(height=self.length, radius=self.radius, count=[12, 12])
        else:
            assert self.mesh is not None
            m = self.mesh.copy() if self.concave or self.decompose else self.mesh.convex_hull
        if self.kind != "mesh":
            m.apply_transform(self.transform)
        return m


@dataclass
class LinkGeometry:
    """A rigid part: what it looks like, how it collides, and how heavy it is."""

    visual: trimesh.Trimesh  # in the link frame
    collision: list[Primitive]
    mass: float  # kg
    com: np.ndarray  # (3,) centre of mass in the link frame
    inertia: np.ndarray  # (3,) diagonal of the inertia tensor about the COM, link axes


@dataclass
class JointedLink:
    """A child link of the base on a prismatic joint.

    ``origin`` is the link frame's position in the object frame at joint position 0;
    ``axis`` is the unit direction (object frame) in which a positive joint position moves
    the link. ``motor`` is ``"friction"`` (a velocity motor at 0 that resists with at most
    ``motor_force`` newtons: the link stays where it is put and can be pushed) or
    ``"spring"`` (a position motor towards 0 with at most ``motor_force``: a button that
    returns when released).
    """

    name: str
    geometry: LinkGeometry
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    motor: str
    motor_force: float


@dataclass
class ObjectGeometry:
    """A built object: base link, optional jointed links, keypoints.

    ``keypoints`` maps a name to ``(link, position)``: ``link`` is ``None`` for the base or
    a jointed link's name, ``position`` is in that link's frame.
    """

    base: LinkGeometry
    links: list[JointedLink] = field(default_factory=list)
    keypoints: dict[str, tuple[str | None, np.ndarray]] = field(default_factory=dict)

    def link(self, name: str) -> JointedLink:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(f"no link {name!r}; links: {[l.name for l in self.links]}")


# ---------------------------------------------------------------------------- helpers


def translation(x: float, y: float, z: float) -> np.ndarray:
    return trimesh.transformations.translation_matrix([x, y, z])


def pose(position, rotation: np.ndarray | None = None) -> np.ndarray:
    """4×4 from a position and an optional 3×3 rotation."""
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    t[:3, 3] = position
    return t


def rot_y(angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, [0, 1, 0])[:3, :3]


def box_part(extents, transform: np.ndarray) -> tuple[trimesh.Trimesh, Primitive]:
    """A box as a visual mesh and as a collision primitive (same pose)."""
    ext = np.asarray(extents, dtype=float)
    mesh = trimesh.creation.box(extents=ext, transform=transform)
    return mesh, Primitive("box", transform, half_extents=tuple(ext / 2))


def cylinder_part(radius: float, length: float, transform: np.ndarray,
                  sections: int = 32) -> tuple[trimesh.Trimesh, Primitive]:
    """A cylinder along the transform's z axis, as mesh and primitive."""
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=sections,
                                     transform=transform)
    return mesh, Primitive("cylinder", transform, radius=radius, length=length)


def revolve(profile: np.ndarray, sections: int = 48) -> trimesh.Trimesh:
    """Revolve a closed (r, z) profile that starts and ends on the axis into a solid."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def hull_primitive(mesh: trimesh.Trimesh) -> Primitive:
    """A convex-hull collision shape of ``mesh`` (for convex solids: bottle, kettle body)."""
    return Primitive("mesh", np.eye(4), mesh=mesh.convex_hull)


def revolved_wall(midline: np.ndarray, thickness: float, *, around: int = 20,
                  overlap: float = 1.2) -> list[Primitive]:
    """Boxes tiling the surface of revolution of a wall's (r, z) midline polyline.

    Each midline segment becomes ``around`` boxes, ``thickness`` thick along the wall
    normal, long as the segment, and ``overlap`` times the arc length wide so that the
    ring has no gaps for small balls to slip through.
    """
    prims: list[Primitive] = []
    mid = np.asarray(midline, dtype=float)
    for (r0, z0), (r1, z1) in zip(mid[:-1], mid[1:]):
        length = float(np.hypot(r1 - r0, z1 - z0))
        if length < 1e-9:
            continue
        dr, dz = (r1 - r0) / length, (z1 - z0) / length
        rm, zm = (r0 + r1) / 2, (z0 + z1) / 2
        width = overlap * 2 * np.pi * max(rm, 1e-3) / around
        for k in range(around):
            th = 2 * np.pi * k / around
            e_r = np.array([np.cos(th), np.sin(th), 0.0])
            e_t = np.array([-np.sin(th), np.cos(th), 0.0])
            a = dr * e_r + np.array([0, 0, dz])
            n = np.cross(e_t, a)  # wall normal, completes a right-handed (n, e_t, a)
            rot = np.column_stack([n, e_t, a])
            centre = rm * e_r + np.array([0, 0, zm])
            prims.append(Primitive("box", pose(centre, rot),
                                   half_extents=(thickness / 2, width / 2, length / 2)))
    return prims


def mass_properties(visual: trimesh.Trimesh, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia diagonal of a uniform solid ``visual`` of ``mass`` kg."""
    volume = float(visual.volume)
    if not np.isfinite(volume) or volume <= 0:
        # Open or inconsistent meshes: treat the convex hull as the solid.
        visual = visual.convex_hull
        volume = float(visual.volume)
    com = np.asarray(visual.center_mass, dtype=float)
    inertia = np.asarray(visual.moment_inertia, dtype=float) * (mass / volume)
    diag = np.clip(np.diag(inertia), 1e-9, None)
    return com, diag


def make_link(parts: list[tuple[trimesh.Trimesh, Primitive]] | None, mass: float, *,
              visual: trimesh.Trimesh | None = None,
              collision: list[Primitive] | None = None) -> LinkGeometry:
    """A link from (mesh, primitive) parts, or from an explicit visual and collision."""
    meshes = [m for m, _ in parts or []]
    prims = [p for _, p in parts or []]
    if visual is not None:
        meshes.insert(0, visual)
    prims.extend(collision or [])
    vis = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    com, inertia = mass_properties(vis, mass)
    return LinkGeometry(visual=vis, collision=prims, mass=mass, com=com, inertia=inertia)
