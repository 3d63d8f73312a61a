"""Procedural, parameterised builders for the object categories (trimesh geometry).

Each builder takes the resolved size parameters of one category (metres, degrees for
angles) and its mass, and returns an :class:`~sim._shapes.ObjectGeometry` in the object's
local frame: origin at the bottom centre of the object's main body (the axis of a bowl,
pan, mug or kettle; the footprint of a box, laptop base or cabinet; the bristles of a
brush), z up, appendages (handles, spouts, lids) extending beyond it. Handles of pans and
mugs point along local +x, a kettle's spout along +x and its handle along -x; a drawer
cabinet's front (and its handle) faces local -x, so an unrotated cabinet placed across
the table faces the robot.

Sizes default to real objects a Franka Panda can handle: graspable parts are thinner
than 0.07 m (the gripper opens to 0.08 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

from sim._shapes import (
    JointedLink,
    ObjectGeometry,
    Primitive,
    box_part,
    cylinder_part,
    hull_primitive,
    make_link,
    pose,
    revolve,
    revolved_wall,
    rot_y,
    translation,
)

Builder = Callable[[dict[str, float], float], ObjectGeometry]


@dataclass(frozen=True)
class Category:
    """A built-in category: its size parameters with defaults, mass, and builder."""

    defaults: dict[str, float]
    mass: float  # kg at scale 1
    static: bool
    build: Builder
    angles: tuple[str, ...] = ()  # parameters in degrees (not multiplied by ``scale``)


CATEGORY_TABLE: dict[str, Category] = {}


def _category(name: str, *, mass: float, static: bool = False, angles: tuple[str, ...] = (),
              **defaults: float) -> Callable[[Builder], Builder]:
    def register(fn: Builder) -> Builder:
        CATEGORY_TABLE[name] = Category(dict(defaults), mass, static, fn, angles)
        return fn
    return register


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _kp(*xyz: float) -> tuple[None, np.ndarray]:
    return None, np.array(xyz, dtype=float)


# ------------------------------------------------------------- thin-walled revolved shells


def _shell_offsets(midline: np.ndarray, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner (r, z) polylines ``thickness / 2`` either side of a wall midline."""
    seg = np.diff(midline, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    seg_n = np.column_stack([seg[:, 1], -seg[:, 0]])  # outward: tangent turned clockwise
    normals = np.empty_like(midline)
    normals[0], normals[-1] = seg_n[0], seg_n[-1]
    for i in range(1, len(midline) - 1):
        n = seg_n[i - 1] + seg_n[i]
        n /= np.linalg.norm(n)
        normals[i] = n / max(float(n @ seg_n[i]), 0.5)  # mitre keeps the wall thickness
    normals[-1] = [1.0 / max(float(seg_n[-1][0]), 0.5), 0.0]  # a flat rim at the top
    outer = midline + normals * thickness / 2
    inner = midline - normals * thickness / 2
    outer[0, 0] = inner[0, 0] = 0.0
    return outer, inner


def _shell(midline: np.ndarray, thickness: float, sections: int = 48) -> trimesh.Trimesh:
    """A watertight thin-walled vessel from a midline starting on the axis at z = t / 2."""
    outer, inner = _shell_offsets(midline, thickness)
    return revolve(np.vstack([outer, inner[::-1]]), sections=sections)


def _shell_collision(midline: np.ndarray, thickness: float, around: int = 24) -> list[Primitive]:
    """Compound collision of a vessel: a base disc plus boxes tiling the side wall."""
    r_base = float(midline[1, 0])
    disc = Primitive("cylinder", translation(0, 0, thickness / 2), radius=r_base,
                     length=thickness)
    return [disc, *revolved_wall(midline[1:], thickness, around=around)]


def _elliptic_wall(r_bottom: float, r_top: float, z_bottom: float, z_top: float,
                   n: int = 6) -> np.ndarray:
    """Quarter-ellipse midline: flat at the bottom, vertical at the rim (a bowl's wall)."""
    phi = np.linspace(0, np.pi / 2, n + 1)
    r = r_bottom + (r_top - r_bottom) * np.sin(phi)
    z = z_bottom + (z_top - z_bottom) * (1 - np.cos(phi))
    return np.column_stack([r, z])


def _vessel_midline(wall: np.ndarray, thickness: float) -> np.ndarray:
    """Prepend the bottom's midline (from the axis) to a side wall midline."""
    return np.vstack([[0.0, thickness / 2], wall])


# -------------------------------------------------------------------------- vessels


@_category("bowl", mass=0.2, radius=0.08, bottom_radius=0.045, height=0.06, wall=0.006)
def _bowl(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A round bowl: flat bottom, elliptic wall, open top. ``radius`` is the outer rim."""
    r, rb, h, t = d["radius"], d["bottom_radius"], d["height"], d["wall"]
    _require(rb < r - t, f"bowl bottom_radius must be below radius - wall, got {rb=}, {r=}, wall={t}")
    _require(2 * t < h, f"bowl wall must be under half the height, got wall={t}, height={h}")
    mid = _vessel_midline(_elliptic_wall(rb, r - t / 2, t / 2, h), t)
    link = make_link(None, mass, visual=_shell(mid, t), collision=_shell_collision(mid, t))
    kps = {"center": _kp(0, 0, h / 2), "inner_bottom": _kp(0, 0, t), "top": _kp(0, 0, h),
           "rim": _kp(r - t / 2, 0, h)}
    return ObjectGeometry(link, keypoints=kps)


@_category("pan", mass=0.6, radius=0.11, bottom_radius=0.09, height=0.045, wall=0.005,
           handle_length=0.15, handle_width=0.025, handle_thickness=0.015)
def _pan(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A frying pan: flat bottom, flared wall, a flat handle along +x at rim height."""
    r, rb, h, t = d["radius"], d["bottom_radius"], d["height"], d["wall"]
    hl, hw, ht = d["handle_length"], d["handle_width"], d["handle_thickness"]
    _require(rb < r - t, f"pan bottom_radius must be below radius - wall, got {rb=}, {r=}, wall={t}")
    _require(ht < h and 2 * t < h, f"pan handle_thickness and 2 * wall must be under height, got {ht=}, wall={t}, {h=}")
    wall = np.array([[rb, t / 2], [rb + 0.25 * (r - t / 2 - rb), t / 2 + 0.3 * (h - t / 2)],
                     [r - t / 2, h]])
    mid = _vessel_midline(wall, t)
    x0 = r - t  # the handle starts inside the wall so that the parts join
    handle = box_part([hl + t, hw, ht], translation(x0 + (hl + t) / 2, 0, h - ht / 2))
    link = make_link([handle], mass, visual=_shell(mid, t), collision=_shell_collision(mid, t))
    kps = {"center": _kp(0, 0, h / 2), "inner_bottom": _kp(0, 0, t), "top": _kp(0, 0, h),
           "rim": _kp(r - t / 2, 0, h), "handle": _kp(r + 0.6 * hl, 0, h - ht / 2),
           "handle_end": _kp(r + hl, 0, h - ht / 2)}
    return ObjectGeometry(link, keypoints=kps)


def _cup_midline(rb: float, r: float, h: float, t: float) -> np.ndarray:
    return _vessel_midline(np.array([[rb - t / 2, t / 2], [r - t / 2, h]]), t)


@_category("cup", mass=0.1, radius=0.035, bottom_radius=0.028, height=0.09, wall=0.004)
def _cup(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A tapered drinking cup, open top, no handle."""
    r, rb, h, t = d["radius"], d["bottom_radius"], d["height"], d["wall"]
    _require(rb <= r and t < rb, f"cup needs wall < bottom_radius <= radius, got wall={t}, {rb=}, {r=}")
    mid = _cup_midline(rb, r, h, t)
    link = make_link(None, mass, visual=_shell(mid, t), collision=_shell_collision(mid, t, 20))
    kps = {"center": _kp(0, 0, h / 2), "inner_bottom": _kp(0, 0, t), "top": _kp(0, 0, h),
           "rim": _kp(r - t / 2, 0, h)}
    return ObjectGeometry(link, keypoints=kps)


def _loop_handle(x_wall: float, reach: float, z0: float, z1: float, th: float,
                 width: float) -> list[tuple[trimesh.Trimesh, Primitive]]:
    """A rectangular loop handle on the +x side: two arms and a vertical grip bar."""
    x_bar = x_wall + reach - th / 2
    arm_len = reach
    parts = [box_part([arm_len, width, th], translation(x_wall + arm_len / 2, 0, z)) for z in
             (z0 + th / 2, z1 - th / 2)]
    parts.append(box_part([th, width, z1 - z0], translation(x_bar, 0, (z0 + z1) / 2)))
    return parts


@_category("mug", mass=0.3, radius=0.04, height=0.095, wall=0.005, handle_reach=0.035,
           handle_height=0.065, handle_thickness=0.012)
def _mug(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A cylindrical mug with a loop handle along +x."""
    r, h, t = d["radius"], d["height"], d["wall"]
    reach, hh, th = d["handle_reach"], d["handle_height"], d["handle_thickness"]
    _require(t < r and hh < h, f"mug needs wall < radius and handle_height < height, got wall={t}, {r=}, {hh=}, {h=}")
    _require(2 * th < hh and th < reach, f"mug handle_thickness too large for handle, got {th=}, {hh=}, {reach=}")
    mid = _cup_midline(r, r, h, t)
    z0 = (h - hh) / 2
    handle = _loop_handle(r - t / 2, reach + t / 2, z0, z0 + hh, th, 0.6 * th + 0.008)
    link = make_link(handle, mass, visual=_shell(mid, t), collision=_shell_collision(mid, t, 20))
    kps = {"center": _kp(0, 0, h / 2), "inner_bottom": _kp(0, 0, t), "top": _kp(0, 0, h),
           "rim": _kp(r - t / 2, 0, h), "handle": _kp(r + reach - th / 2, 0, h / 2)}
    return ObjectGeometry(link, keypoints=kps)


@_category("bin", mass=0.4, length=0.24, width=0.18, height=0.09, wall=0.006)
def _bin(d: dict[str, float], mass: float) -> ObjectGeometry:
    """An open-topped rectangular bin (a box without its lid)."""
    ln, w, h, t = d["length"], d["width"], d["height"], d["wall"]
    _require(2 * t < min(ln, w, h), f"bin wall must be under half of each side, got wall={t}")
    parts = _open_box(ln, w, h, t, np.eye(4))
    kps = {"center": _kp(0, 0, h / 2), "inner_bottom": _kp(0, 0, t), "top": _kp(0, 0, h),
           "rim": _kp(ln / 2 - t / 2, 0, h)}
    return ObjectGeometry(make_link(parts, mass), keypoints=kps)


def _open_box(ln: float, w: float, h: float, t: float,
              frame: np.ndarray) -> list[tuple[trimesh.Trimesh, Primitive]]:
    """Bottom and four walls of an open box with its bottom centre at ``frame``."""
    specs = [
        ([ln, w, t], (0, 0, t / 2)),
        ([t, w, h - t], (ln / 2 - t / 2, 0, t + (h - t) / 2)),
        ([t, w, h - t], (-ln / 2 + t / 2, 0, t + (h - t) / 2)),
        ([ln - 2 * t, t, h - t], (0, w / 2 - t / 2, t + (h - t) / 2)),
        ([ln - 2 * t, t, h - t], (0, -w / 2 + t / 2, t + (h - t) / 2)),
    ]
    return [box_part(ext, frame @ translation(*pos)) for ext, pos in specs]


# -------------------------------------------------------------------------- solids


@_category("bottle", mass=0.3, radius=0.03, height=0.2, neck_radius=0.013, neck_height=0.035,
           shoulder_height=0.04)
def _bottle(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A bottle: cylindrical body, conical shoulder, neck (capped: a solid)."""
    r, h, rn, hn, hs = (d[k] for k in ("radius", "height", "neck_radius", "neck_height",
                                        "shoulder_height"))
    _require(rn < r, f"bottle neck_radius must be below radius, got {rn=}, {r=}")
    _require(hn + hs < h, f"bottle neck_height + shoulder_height must be under height, got {hn=}, {hs=}, {h=}")
    zb = h - hn - hs
    profile = [[0, 0], [r - 0.003, 0], [r, 0.003], [r, zb], [rn, h - hn], [rn, h], [0, h]]
    vis = revolve(np.array(profile), sections=32)
    link = make_link(None, mass, visual=vis, collision=[hull_primitive(vis)])
    kps = {"center": _kp(0, 0, h / 2), "body": _kp(0, 0, zb / 2), "neck": _kp(0, 0, h - hn / 2),
           "top": _kp(0, 0, h), "bottom": _kp(0, 0, 0)}
    return ObjectGeometry(link, keypoints=kps)


@_category("can", mass=0.35, radius=0.033, height=0.12)
def _can(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A drinks or food can: a cylinder."""
    r, h = d["radius"], d["height"]
    part = cylinder_part(r, h, translation(0, 0, h / 2))
    kps = {"center": _kp(0, 0, h / 2), "top": _kp(0, 0, h)}
    return ObjectGeometry(make_link([part], mass), keypoints=kps)


def _cuboid(ln: float, w: float, h: float, mass: float) -> ObjectGeometry:
    part = box_part([ln, w, h], translation(0, 0, h / 2))
    kps = {"center": _kp(0, 0, h / 2), "top": _kp(0, 0, h)}
    return ObjectGeometry(make_link([part], mass), keypoints=kps)


@_category("box", mass=0.2, length=0.1, width=0.06, height=0.06)
def _box(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A closed cardboard box (``width`` along y is the grasp width)."""
    return _cuboid(d["length"], d["width"], d["height"], mass)


@_category("block", mass=0.1, length=0.06, width=0.04, height=0.04)
def _block(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A rectangular toy block."""
    return _cuboid(d["length"], d["width"], d["height"], mass)


@_category("cube", mass=0.1, size=0.05)
def _cube(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A cube of edge ``size``."""
    return _cuboid(d["size"], d["size"], d["size"], mass)


@_category("phone", mass=0.17, length=0.15, width=0.072, height=0.008)
def _phone(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A smartphone lying flat, long side along x."""
    return _cuboid(d["length"], d["width"], d["height"], mass)


@_category("sphere", mass=0.004, radius=0.008)
def _sphere(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A ball (the pour task's small spheres by default)."""
    r = d["radius"]
    vis = trimesh.creation.icosphere(subdivisions=2, radius=r)
    vis.apply_translation([0, 0, r])
    link = make_link(None, mass, visual=vis,
                     collision=[Primitive("sphere", translation(0, 0, r), radius=r)])
    return ObjectGeometry(link, keypoints={"center": _kp(0, 0, r), "top": _kp(0, 0, 2 * r)})


@_category("plate", mass=0.3, radius=0.1, height=0.018, rim_width=0.025, thickness=0.005)
def _plate(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A dinner plate: a shallow dish (its collision is the dish's convex hull)."""
    r, h, rw, t = d["radius"], d["height"], d["rim_width"], d["thickness"]
    _require(rw < r and t < h, f"plate needs rim_width < radius and thickness < height, got {rw=}, {r=}, {t=}, {h=}")
    rb = 0.7 * (r - rw)
    profile = [[0, 0], [rb, 0], [r, h - t], [r, h], [r - t, h], [r - rw, t + 0.3 * (h - t)],
               [0, t]]
    vis = revolve(np.array(profile), sections=48)
    link = make_link(None, mass, visual=vis, collision=[hull_primitive(vis)])
    return ObjectGeometry(link, keypoints={"center": _kp(0, 0, t), "top": _kp(0, 0, h),
                                           "rim": _kp(r - t / 2, 0, h - t / 2)})


@_category("tape", mass=0.12, outer_radius=0.05, inner_radius=0.038, height=0.045)
def _tape(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A roll of tape lying flat: an annulus (hollow core, grasp the wall from above)."""
    ro, ri, h = d["outer_radius"], d["inner_radius"], d["height"]
    _require(ri < ro, f"tape inner_radius must be below outer_radius, got {ri=}, {ro=}")
    vis = trimesh.creation.annulus(r_min=ri, r_max=ro, height=h, sections=48)
    vis.apply_translation([0, 0, h / 2])
    wall = revolved_wall(np.array([[(ri + ro) / 2, 0.0], [(ri + ro) / 2, h]]), ro - ri,
                         around=16, overlap=1.1)
    link = make_link(None, mass, visual=vis, collision=wall)
    return ObjectGeometry(link, keypoints={"center": _kp(0, 0, h / 2), "top": _kp(0, 0, h),
                                           "rim": _kp((ri + ro) / 2, 0, h)})


@_category("kettle", mass=0.9, radius=0.075, height=0.17, spout_length=0.09,
           spout_radius=0.012, handle_reach=0.045, handle_thickness=0.018)
def _kettle(d: dict[str, float], mass: float) -> ObjectGeometry:
    """An electric kettle: a tapered body with a lid knob, a spout (+x), a handle (-x)."""
    r, h, sl, sr = d["radius"], d["height"], d["spout_length"], d["spout_radius"]
    reach, th = d["handle_reach"], d["handle_thickness"]
    _require(sr < r and th < h / 3, f"kettle spout_radius < radius and handle_thickness < height / 3 needed, got {sr=}, {th=}")
    hb = 0.9 * h  # body; the knob makes up the rest
    profile = [[0, 0], [r, 0], [r, 0.55 * hb], [0.8 * r, hb], [0.2 * r, hb], [0.2 * r, h],
               [0, h]]
    body = revolve(np.array(profile), sections=40)
    tilt = np.radians(50)
    spout_dir = np.array([np.sin(tilt), 0, np.cos(tilt)])
    start = np.array([0.8 * r, 0, 0.35 * hb])
    spout = cylinder_part(sr, sl, pose(start + spout_dir * sl / 2, rot_y(tilt)), sections=16)
    z0, z1 = 0.25 * hb, 0.85 * hb
    handle = _loop_handle(0.0, r + reach, z0, z1, th, 0.03)
    flip = pose([0, 0, 0], np.diag([-1.0, -1.0, 1.0]))
    handle = [(m.apply_transform(flip), Primitive(p.kind, flip @ p.transform, p.half_extents))
              for m, p in handle]
    link = make_link([spout, *handle], mass, visual=body, collision=[hull_primitive(body)])
    tip = start + spout_dir * sl
    kps = {"center": _kp(0, 0, h / 2), "top": _kp(0, 0, h), "spout_tip": _kp(*tip),
           "handle": _kp(-(r + reach - th / 2), 0, (z0 + z1) / 2)}
    return ObjectGeometry(link, keypoints=kps)


@_category("laptop", mass=1.4, angles=("open_angle",), length=0.22, width=0.32,
           base_height=0.018, lid_height=0.007, open_angle=110.0)
def _laptop(d: dict[str, float], mass: float) -> ObjectGeometry:
    """An open laptop: keyboard base (front towards -x), lid hinged at the back (+x)."""
    ln, w, hb, hl, ang = (d[k] for k in ("length", "width", "base_height", "lid_height",
                                          "open_angle"))
    _require(0 < ang <= 180, f"laptop open_angle must be in (0, 180] degrees, got {ang}")
    base = box_part([ln, w, hb], translation(0, 0, hb / 2))
    a = np.radians(ang)
    # Lid frame: rotate about the hinge (back top edge) so the lid leaves the base by ``a``.
    hinge = np.array([ln / 2, 0, hb])
    rot = rot_y(a)  # maps -x (the closed lid's direction) to (-cos a, 0, sin a)
    lid_dir = rot @ np.array([-1.0, 0, 0])
    lid_centre = hinge + lid_dir * ln / 2 + rot @ np.array([0, 0, hl / 2])
    lid = box_part([ln, w, hl], pose(lid_centre, rot))
    kps = {"center": _kp(0, 0, hb / 2), "top": _kp(0, 0, hb),
           "lid_top": _kp(*(hinge + lid_dir * ln)), "front": _kp(-ln / 2, 0, hb / 2)}
    return ObjectGeometry(make_link([base, lid], mass), keypoints=kps)


@_category("brush", mass=0.08, head_length=0.05, head_width=0.08, head_height=0.02,
           bristle_height=0.025, handle_length=0.16, handle_width=0.022,
           handle_thickness=0.016)
def _brush(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A scrubbing brush: bristles down at the origin, the handle sloping down along -x.

    The handle's end rests on the table, so the brush lies stably on bristles and handle.
    """
    hl, hw, hh, bh = d["head_length"], d["head_width"], d["head_height"], d["bristle_height"]
    ln, w, th = d["handle_length"], d["handle_width"], d["handle_thickness"]
    _require(th < bh + hh, f"brush handle_thickness must be under bristle_height + head_height, got {th=}")
    inset = min(0.006, hl / 4, hw / 4)
    bristles = box_part([hl - inset, hw - inset, bh], translation(0, 0, bh / 2))
    head = box_part([hl, hw, hh], translation(0, 0, bh + hh / 2))
    start = np.array([-hl / 2 + 0.01, 0, bh + hh / 2])  # the handle starts inside the head
    drop = start[2] - th / 2
    slope = np.arcsin(np.clip(drop / ln, -1, 1))
    direction = np.array([-np.cos(slope), 0, -np.sin(slope)])
    centre = start + direction * ln / 2
    handle = box_part([ln, w, th], pose(centre, rot_y(-slope)))
    grasp = start + direction * 0.55 * ln
    kps = {"center": _kp(0, 0, (bh + hh) / 2), "top": _kp(0, 0, bh + hh), "head": _kp(0, 0, bh + hh),
           "bristles": _kp(0, 0, 0), "handle": _kp(*grasp),
           "handle_end": _kp(*(start + direction * ln))}
    return ObjectGeometry(make_link([bristles, head, handle], mass), keypoints=kps)


@_category("table", mass=25.0, static=True, length=0.9, width=1.4, height=0.7, top_thickness=0.04,
           leg_width=0.05)
def _table(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A table (spawn at z = -height to put its top at z = 0)."""
    ln, w, h, tt, lw = (d[k] for k in ("length", "width", "height", "top_thickness", "leg_width"))
    _require(tt < h and 2 * lw < min(ln, w), f"table needs top_thickness < height and legs narrower than the top, got {tt=}, {lw=}")
    parts = [box_part([ln, w, tt], translation(0, 0, h - tt / 2))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box_part([lw, lw, h - tt], translation(
                sx * (ln / 2 - lw / 2), sy * (w / 2 - lw / 2), (h - tt) / 2)))
    return ObjectGeometry(make_link(parts, mass), keypoints={"top": _kp(0, 0, h)})


# --------------------------------------------------------------------- articulated


@_category("drawer", mass=4.0, static=True, depth=0.3, width=0.36, height=0.16, wall=0.012,
           drawer_wall=0.008, travel=0.2, handle_length=0.12, handle_thickness=0.016,
           handle_offset=0.04, drawer_mass=0.5)
def _drawer(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A cabinet with one open-topped sliding drawer, front and handle facing local -x.

    The drawer link sits on a prismatic joint: position 0 is closed, ``travel`` fully open,
    positive positions move the drawer along local -x. Its link frame is the drawer's
    bottom centre; the handle is a bar ``handle_offset`` in front of the front panel.
    """
    D, W, H, t, dt = d["depth"], d["width"], d["height"], d["wall"], d["drawer_wall"]
    travel, hl, ht, ho = d["travel"], d["handle_length"], d["handle_thickness"], d["handle_offset"]
    gap = 0.003
    dd, dw, dh = D - t - gap, W - 2 * t - 2 * gap, H - 2 * t - 2 * gap  # drawer outer
    _require(3 * dt < min(dd, dw, dh) and 3 * t < min(D, W, H), f"drawer walls too thick for its size, got wall={t}, drawer_wall={dt}")
    _require(travel < dd, f"drawer travel must be under its depth {dd:.3f}, got {travel=}")
    _require(hl < dw and ht < ho, f"drawer handle must be narrower than the drawer and thinner than its offset, got {hl=}, {ht=}, {ho=}")
    carcass = [
        box_part([D, W, t], translation(0, 0, t / 2)),
        box_part([D, W, t], translation(0, 0, H - t / 2)),
        box_part([D, t, H - 2 * t], translation(0, W / 2 - t / 2, H / 2)),
        box_part([D, t, H - 2 * t], translation(0, -W / 2 + t / 2, H / 2)),
        box_part([t, W - 2 * t, H - 2 * t], translation(D / 2 - t / 2, 0, H / 2)),
    ]
    base = make_link(carcass, mass)
    # Drawer link frame: bottom centre of the drawer box, closed.
    origin = np.array([-D / 2 + dd / 2, 0, t + gap])
    parts = _open_box(dd, dw, dh, dt, np.eye(4))
    front_x = -dd / 2 - dt  # the front panel covers the cabinet's opening from outside
    parts.append(box_part([dt, W - 2 * gap, H - 2 * gap], translation(front_x + dt / 2, 0, dh / 2)))
    zc = dh / 2
    bar_x = front_x - ho
    parts.append(box_part([ht, hl, ht], translation(bar_x, 0, zc)))
    post = 0.012
    for sy in (-1, 1):
        parts.append(box_part([ho, post, post],
                              translation(front_x - ho / 2, sy * (hl / 2 - post / 2), zc)))
    drawer = make_link(parts, d["drawer_mass"])
    link = JointedLink("drawer", drawer, origin, np.array([-1.0, 0, 0]), 0.0, travel,
                       "friction", 2.0)
    kps = {"center": _kp(0, 0, H / 2), "top": _kp(0, 0, H),
           "handle": ("drawer", np.array([bar_x, 0, zc])),
           "interior": ("drawer", np.array([0, 0, dt])),
           # Where to drop an item of radius <= 0.05 m: exposed once the drawer is open by
           # at least 0.12 m (the cabinet's top covers the rest).
           "interior_front": ("drawer", np.array([-dd / 2 + dt + 0.06, 0, dt]))}
    return ObjectGeometry(base, links=[link], keypoints=kps)


@_category("button", mass=0.3, static=True, base_radius=0.04, base_height=0.02, cap_radius=0.022,
           cap_height=0.015, travel=0.01, cap_mass=0.02)
def _button(d: dict[str, float], mass: float) -> ObjectGeometry:
    """A push button: a round housing and a cap on a spring-returned prismatic joint.

    Joint position 0 is released, ``travel`` fully pressed; positive moves the cap down.
    """
    rb, hb, rc, hc, travel = (d[k] for k in ("base_radius", "base_height", "cap_radius",
                                              "cap_height", "travel"))
    _require(rc < rb, f"button cap_radius must be below base_radius, got {rc=}, {rb=}")
    _require(travel < hb, f"button travel must be under base_height, got {travel=}, {hb=}")
    base = make_link([cylinder_part(rb, hb, translation(0, 0, hb / 2))], mass)
    cap = make_link([cylinder_part(rc, hc, translation(0, 0, hc / 2))], d["cap_mass"])
    link = JointedLink("button", cap, np.array([0, 0, hb]), np.array([0, 0, -1.0]), 0.0,
                       travel, "spring", 4.0)
    kps = {"center": _kp(0, 0, (hb + hc) / 2), "top": ("button", np.array([0, 0, hc]))}
    return ObjectGeometry(base, links=[link], keypoints=kps)
