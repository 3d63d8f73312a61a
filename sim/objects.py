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
mesh files collide as exact concave triangle meshes. Compound walls keep pybullet's 1 mm
convex-hull margin (thinner walls let 4 mm balls tunnel), so a bowl, pan, mug or cup rests
1 mm above the table and its contents 1 mm above its floor; solid hulls are inset by it.

pybullet reports a body's base pose at its centre of mass, not at the local origin: use
:meth:`SpawnedObject.pose` and :meth:`SpawnedObject.set_pose`, which speak the local frame.
"""


from __future__ import annotations

from sim._bodies import SpawnedObject, remove, spawn
from sim._mesh_cache import CACHE_ENV, VHACD_PARAMS, cache_dir, decompose
from sim._spec import (
    COLLISION_MODES,
    MESH_DEFAULT_MASS,
    MESH_SUFFIXES,
    ObjectSpec,
    geometry,
    keypoints,
    object_mesh,
    parameters,
)

__all__ = [
    "CACHE_ENV",
    "COLLISION_MODES",
    "MESH_DEFAULT_MASS",
    "MESH_SUFFIXES",
    "VHACD_PARAMS",
    "ObjectSpec",
    "SpawnedObject",
    "cache_dir",
    "decompose",
    "geometry",
    "keypoints",
    "object_mesh",
    "parameters",
    "remove",
    "spawn",
]
