"""On-disk cache of generated meshes: OBJ files for pybullet, V-HACD decompositions.

Files are named by a hash of their content (and of the V-HACD parameters), written
atomically, and shared by every process that points ``$LAN_O3DP_CACHE`` at the same folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pybullet as p
import trimesh

from sim._shapes import Primitive

CACHE_ENV = "LAN_O3DP_CACHE"
# V-HACD settings used for decompositions (part of the cache key).
VHACD_PARAMS: dict[str, float] = {"resolution": 100000, "concavity": 0.0025,
                                  "maxNumVerticesPerCH": 64}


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


def obj_file(mesh: trimesh.Trimesh, *, smooth: bool = False) -> str:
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
        src = obj_file(mesh)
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



# pybullet pads convex-hull shapes by a collision margin (measured: a hull bottle rests
# 0.99 mm above the ground plane; native boxes and cylinders rest at 0). Solid hulls are
# inset by it so that they touch where their meshes do; compound walls (over 16 parts,
# written as hulls) keep the padding, so vessels stand 1 mm high.
_HULL_MARGIN = 0.001


def inset(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` scaled about its bounding-box centre so each side moves in by the margin."""
    lo, hi = mesh.bounds
    ext = hi - lo
    factor = np.where(ext > 4 * _HULL_MARGIN, (ext - 2 * _HULL_MARGIN) / np.maximum(ext, 1e-12), 1.0)
    centre = (lo + hi) / 2
    return trimesh.Trimesh((mesh.vertices - centre) * factor + centre, mesh.faces, process=False)


def _prims_key(prims: Sequence[Primitive], offset: np.ndarray) -> str:
    """A digest of everything :func:`compound_obj` writes for ``prims`` and ``offset``."""
    h = hashlib.sha1(np.asarray(offset, np.float64).tobytes())
    for prim in prims:
        h.update(repr((prim.kind, prim.half_extents, prim.radius, prim.length, prim.concave, prim.decompose)).encode())
        h.update(np.asarray(prim.transform, np.float64).tobytes())
        if prim.mesh is not None:
            h.update(_mesh_hash(prim.mesh).encode())
    return h.hexdigest()


# compound_obj's files by their primitives: a pour scene's bowl and pan are ~390 boxes each, and
# meshing and writing them again took about 0.45 s a body, most of a studio reset (measured).
_COMPOUNDS: dict[str, str] = {}


def compound_obj(prims: Sequence[Primitive], offset: np.ndarray) -> str:
    """Write ``prims`` (shifted by ``offset``) as a multi-object OBJ of convex parts."""
    key = _prims_key(prims, offset)
    known = _COMPOUNDS.get(key)
    if known is not None and os.path.exists(known):
        return known
    _COMPOUNDS[key] = path = _write_compound(prims, offset)
    return path


def _write_compound(prims: Sequence[Primitive], offset: np.ndarray) -> str:
    parts: list[trimesh.Trimesh] = []
    for prim in prims:
        if prim.decompose:
            parts.extend(inset(part) for part in decompose(prim.mesh))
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
