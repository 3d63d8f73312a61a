"""The object library: sizes, round trips, pybullet bodies, hollow vessels, joints, mesh files."""

from __future__ import annotations

import json
import math

import numpy as np
import pybullet as p
import pytest
import trimesh

from sim.objects import ObjectSpec, keypoints, object_mesh, parameters, remove, spawn
from sim._builders import CATEGORY_TABLE

# Expected bounding-box extents (x, y, z) from the resolved size parameters; None = unchecked.
EXTENTS = {
    "bowl": lambda d: (2 * d["radius"], 2 * d["radius"], d["height"]),
    "pan": lambda d: (2 * d["radius"] + d["handle_length"], 2 * d["radius"], d["height"]),
    "cup": lambda d: (2 * d["radius"], 2 * d["radius"], d["height"]),
    "mug": lambda d: (2 * d["radius"] + d["handle_reach"], 2 * d["radius"], d["height"]),
    "bin": lambda d: (d["length"], d["width"], d["height"]),
    "bottle": lambda d: (2 * d["radius"], 2 * d["radius"], d["height"]),
    "can": lambda d: (2 * d["radius"], 2 * d["radius"], d["height"]),
    "box": lambda d: (d["length"], d["width"], d["height"]),
    "block": lambda d: (d["length"], d["width"], d["height"]),
    "cube": lambda d: (d["size"],) * 3,
    "phone": lambda d: (d["length"], d["width"], d["height"]),
    "sphere": lambda d: (2 * d["radius"],) * 3,
    "plate": lambda d: (2 * d["radius"], 2 * d["radius"], d["height"]),
    "tape": lambda d: (2 * d["outer_radius"], 2 * d["outer_radius"], d["height"]),
    "kettle": lambda d: (None, 2 * d["radius"], d["height"]),
    "laptop": lambda d: (None, d["width"], d["base_height"] + d["length"]
                         * math.sin(math.radians(d["open_angle"]))
                         + d["lid_height"] * abs(math.cos(math.radians(d["open_angle"])))),
    "brush": lambda d: (None, d["head_width"], d["bristle_height"] + d["head_height"]),
    "table": lambda d: (d["length"], d["width"], d["height"]),
    "drawer": lambda d: (d["depth"] + d["drawer_wall"] + d["handle_offset"]
                         + d["handle_thickness"] / 2, d["width"], d["height"]),
    "button": lambda d: (2 * d["base_radius"], 2 * d["base_radius"],
                         d["base_height"] + d["cap_height"]),
}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LAN_O3DP_CACHE", str(tmp_path_factory.getbasetemp() / "object-cache"))


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(1 / 240, physicsClientId=cid)
    plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
    p.createMultiBody(0, plane, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def _aabb(cid: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of a body over all its links."""
    boxes = [p.getAABB(body, link, physicsClientId=cid)
             for link in range(-1, p.getNumJoints(body, physicsClientId=cid))]
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def _step(cid: int, n: int) -> None:
    for _ in range(n):
        p.stepSimulation(physicsClientId=cid)


def test_every_category_has_an_extent_check():
    assert set(EXTENTS) == set(CATEGORY_TABLE)


@pytest.mark.parametrize("category", sorted(CATEGORY_TABLE))
def test_mesh_is_valid_and_has_the_requested_size(category):
    # A non-default instance: one parameter changed and a scale, so the check is not of defaults.
    first = next(k for k in parameters(category) if k not in ("open_angle",))
    spec = ObjectSpec("thing", category, "blue", size={first: parameters(category)[first] * 1.1},
                      scale=1.2)
    mesh = object_mesh(spec)
    assert mesh.is_watertight and mesh.volume > 0
    assert np.all(np.isfinite(mesh.vertices))
    dims = spec.dims
    assert dims[first] == pytest.approx(parameters(category)[first] * 1.1 * 1.2)
    for axis, want in enumerate(EXTENTS[category](dims)):
        if want is not None:
            assert mesh.extents[axis] == pytest.approx(want, rel=0.02, abs=1e-3), (axis, dims)
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-6)  # bottom on z = 0


def test_default_graspable_parts_fit_the_panda_gripper():
    grasp_widths = {
        "bottle": 2 * parameters("bottle")["radius"],
        "cube": parameters("cube")["size"],
        "block": parameters("block")["width"],
        "box": parameters("box")["width"],
        "tape wall": parameters("tape")["outer_radius"] - parameters("tape")["inner_radius"],
        "brush handle": parameters("brush")["handle_width"],
        "pan handle": parameters("pan")["handle_width"],
        "mug handle": parameters("mug")["handle_thickness"],
        "drawer handle": parameters("drawer")["handle_thickness"],
        "bowl wall": parameters("bowl")["wall"],
        "can": 2 * parameters("can")["radius"],
    }
    assert max(grasp_widths.values()) < 0.07, grasp_widths


def test_spec_round_trips_through_json(tmp_path):
    mesh_file = tmp_path / "part.obj"
    trimesh.creation.box(extents=[0.05, 0.04, 0.03]).export(mesh_file)
    specs = [
        ObjectSpec("bowl", "bowl", "red", size={"radius": 0.07}, scale=1.1),
        ObjectSpec("drawer", "drawer", "brown", mass=3.0),
        ObjectSpec("pan", "pan", "black", static=True),
        ObjectSpec("thing", "mesh", "green", mesh_path=str(mesh_file), scale=2.0, mass=0.2),
    ]
    for spec in specs:
        data = json.loads(json.dumps(spec.to_dict()))
        again = ObjectSpec.from_dict(data)
        assert again.to_dict() == data
        assert again == ObjectSpec.from_dict(spec.to_dict())
        assert again.dims == spec.dims and again.mass_kg == spec.mass_kg
        assert again.is_static == spec.is_static
        np.testing.assert_array_equal(object_mesh(again).vertices, object_mesh(spec).vertices)


@pytest.mark.parametrize("category", sorted(CATEGORY_TABLE))
def test_every_category_spawns_and_rests_on_the_table(client, category):
    spec = ObjectSpec(category, category, "green")
    obj = spawn(client, spec, [0.5, 0.1, 0.0])
    _step(client, 120)
    pos, quat = obj.pose(client)
    assert np.all(np.isfinite(pos))
    assert np.linalg.norm(pos - [0.5, 0.1, 0.0]) < 0.02, pos
    aabb_lo, aabb_hi = _aabb(client, obj.body_id)
    assert aabb_lo[2] > -0.005
    height = object_mesh(spec).extents[2]
    assert aabb_hi[2] == pytest.approx(height, abs=0.01)
    assert p.getVisualShapeData(obj.body_id, physicsClientId=client)[0][7][:3] == pytest.approx(
        spec.rgba[:3], abs=1e-3)
    remove(client, obj)
    assert obj.body_id not in [p.getBodyUniqueId(i, physicsClientId=client)
                               for i in range(p.getNumBodies(physicsClientId=client))]


def test_pose_speaks_the_local_frame(client):
    spec = ObjectSpec("pan", "pan", "black")
    obj = spawn(client, spec, [0.3, -0.2, 0.1], (0, 0, math.sin(0.4), math.cos(0.4)))
    pos, quat = obj.pose(client)
    np.testing.assert_allclose(pos, [0.3, -0.2, 0.1], atol=1e-6)
    obj.set_pose(client, [0.4, 0.0, 0.0])
    handle = obj.keypoints_world(client)["handle"]
    np.testing.assert_allclose(handle, np.array([0.4, 0, 0]) + keypoints(spec)["handle"], atol=1e-6)


def test_bowl_is_hollow(client):
    spec = ObjectSpec("bowl", "bowl", "red")
    d = spec.dims
    bowl = spawn(client, spec, [0.5, 0.0, 0.0], )
    hit = p.rayTest([0.5, 0, 0.3], [0.5, 0, -0.1], physicsClientId=client)[0]
    assert hit[0] == bowl.body_id
    assert hit[3][2] == pytest.approx(d["wall"], abs=0.002)  # the inner floor, not the rim
    rim = p.rayTest([0.5 + d["radius"] - d["wall"] / 2, 0, 0.3],
                    [0.5 + d["radius"] - d["wall"] / 2, 0, -0.1], physicsClientId=client)[0]
    assert rim[3][2] == pytest.approx(d["height"], abs=0.002)
    ball = spawn(client, ObjectSpec("ball", "sphere", "blue"), [0.5, 0.0, 0.1])
    _step(client, 240)
    pos, _ = ball.pose(client)
    assert pos[2] < d["height"] / 3
    assert np.hypot(pos[0] - 0.5, pos[1]) < d["bottom_radius"]


def test_a_single_convex_hull_would_fill_the_bowl(client):
    # Why the compound collision matters: the hull option makes the bowl solid.
    spec = ObjectSpec("bowl", "bowl", "red", collision="hull")
    bowl = spawn(client, spec, [0.5, 0.0, 0.0])
    hit = p.rayTest([0.5, 0, 0.3], [0.5, 0, -0.1], physicsClientId=client)[0]
    assert hit[0] == bowl.body_id and hit[3][2] == pytest.approx(spec.dims["height"], abs=0.002)


def test_category_defaults_resolve_static():
    assert ObjectSpec("d", "drawer").static is True
    assert ObjectSpec("b", "bowl").static is False
    assert ObjectSpec("b", "bowl", static=True).static is True
    assert ObjectSpec("t", "table").to_dict()["static"] is True


@pytest.mark.parametrize("radius", [0.008, 0.004])
def test_small_spheres_stay_in_the_bowl(client, radius):
    spec = ObjectSpec("bowl", "bowl", "red")
    d = spec.dims
    spawn(client, spec, [0.5, 0.0, 0.0])
    rng = np.random.default_rng(0)
    balls = [spawn(client, ObjectSpec(f"s{i}", "sphere", "blue", size={"radius": radius}),
                   [0.5 + rng.uniform(-0.025, 0.025), rng.uniform(-0.025, 0.025), 0.08 + 0.02 * i])
             for i in range(9)]
    _step(client, 480)  # 2 s at 240 Hz
    for ball in balls:
        pos, _ = ball.pose(client)
        assert np.hypot(pos[0] - 0.5, pos[1]) < d["radius"] - d["wall"], pos
        assert d["wall"] - 0.002 < pos[2] < d["height"], pos


def test_drawer_slides_within_its_limits_and_a_push_closes_it(client):
    spec = ObjectSpec("drawer", "drawer", "brown")
    drawer = spawn(client, spec, [0.6, 0.0, 0.0])
    j = drawer.drawer_joint
    assert j is not None and drawer.joint_position(client) == pytest.approx(0.0, abs=1e-6)
    lo, hi = drawer.joint_limits()
    assert (lo, hi) == (0.0, spec.dims["travel"])
    handle0 = drawer.keypoints_world(client)["handle"]
    np.testing.assert_allclose(handle0, np.array([0.6, 0, 0]) + keypoints(spec)["handle"], atol=1e-6)
    for _ in range(360):  # pull the handle towards the robot (-x) with 20 N
        h = drawer.keypoints_world(client)["handle"]
        p.applyExternalForce(drawer.body_id, j, [-20, 0, 0], h.tolist(), p.WORLD_FRAME,
                             physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
    assert drawer.joint_position(client) == pytest.approx(hi, abs=2e-3)  # stops at the limit
    handle = drawer.keypoints_world(client)["handle"]
    np.testing.assert_allclose(handle - handle0, [-drawer.joint_position(client), 0, 0], atol=1e-4)
    _step(client, 240)
    assert drawer.joint_position(client) == pytest.approx(hi, abs=2e-3)  # stays open when let go
    for _ in range(480):  # push it shut
        h = drawer.keypoints_world(client)["handle"]
        p.applyExternalForce(drawer.body_id, j, [15, 0, 0], h.tolist(), p.WORLD_FRAME,
                             physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
    assert drawer.joint_position(client) == pytest.approx(0.0, abs=2e-3)


def spec_depth_half() -> float:
    return parameters("drawer")["depth"] / 2


def test_open_drawer_holds_a_tape_roll(client):
    drawer = spawn(client, ObjectSpec("drawer", "drawer", "brown"), [0.6, 0.0, 0.0])
    drawer.set_joint_position(client, 0.15)
    spot = drawer.keypoints_world(client)["interior_front"]
    tape_spec = ObjectSpec("tape", "tape", "yellow")
    # The drop spot lies in front of the cabinet's top, with room for the whole roll.
    cabinet_front = 0.6 - spec_depth_half()
    assert spot[0] + tape_spec.dims["outer_radius"] < cabinet_front
    tape = spawn(client, tape_spec, spot + [0, 0, 0.03])
    _step(client, 240)
    pos, _ = tape.pose(client)
    assert pos[2] == pytest.approx(spot[2], abs=0.004)  # rests on the drawer's floor
    assert np.linalg.norm(pos[:2] - spot[:2]) < 0.01
    for _ in range(480):  # push it shut: the roll rides in on the drawer's floor
        h = drawer.keypoints_world(client)["handle"]
        p.applyExternalForce(drawer.body_id, drawer.drawer_joint, [15, 0, 0], h.tolist(),
                             p.WORLD_FRAME, physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
    assert drawer.joint_position(client) == pytest.approx(0.0, abs=2e-3)
    pos, _ = tape.pose(client)
    assert cabinet_front < pos[0] - tape_spec.dims["outer_radius"] + 0.01


def test_button_presses_and_springs_back(client):
    button = spawn(client, ObjectSpec("button", "button", "red"), [0.4, 0.2, 0.0])
    assert not button.is_pressed(client)
    for _ in range(120):
        top = button.keypoints_world(client)["top"]
        p.applyExternalForce(button.body_id, button.button_joint, [0, 0, -10], top.tolist(),
                             p.WORLD_FRAME, physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
    assert button.is_pressed(client)
    assert button.joint_position(client) == pytest.approx(button.joint_limits()[1], abs=1e-3)
    _step(client, 240)
    assert not button.is_pressed(client)
    assert button.joint_position(client) == pytest.approx(0.0, abs=1e-3)


def _l_shape() -> trimesh.Trimesh:
    a = trimesh.creation.box(extents=[0.12, 0.03, 0.03], transform=trimesh.transformations.translation_matrix([0, 0, 0.015]))
    b = trimesh.creation.box(extents=[0.03, 0.1, 0.03], transform=trimesh.transformations.translation_matrix([0.045, 0.035, 0.015]))
    return trimesh.boolean.union([a, b])


@pytest.mark.parametrize("suffix,static", [(".obj", False), (".stl", True), (".stl", False)])
def test_mesh_file_loads_as_an_object(client, tmp_path, suffix, static):
    path = tmp_path / f"part{suffix}"
    mesh = trimesh.creation.box(extents=[0.06, 0.04, 0.05]) if suffix == ".obj" else _l_shape()
    mesh.export(path)
    spec = ObjectSpec("part", "mesh", "purple", mesh_path=str(path), static=static)
    local = object_mesh(spec)
    np.testing.assert_allclose(local.extents, mesh.extents, atol=1e-6)
    assert local.bounds[0][2] == pytest.approx(0.0, abs=1e-9)
    obj = spawn(client, spec, [0.5, 0.0, 0.0])
    _step(client, 120)
    lo, hi = _aabb(client, obj.body_id)
    np.testing.assert_allclose(np.subtract(hi, lo), mesh.extents, atol=0.006)
    assert lo[2] > -0.003
    if suffix == ".stl":
        # The L's inner corner is empty: a ray there misses it (no single convex hull).
        hit = p.rayTest([0.5, 0.01, 0.2], [0.5, 0.01, 0.005], physicsClientId=client)[0]
        assert hit[0] != obj.body_id


@pytest.mark.parametrize("kwargs,words", [
    (dict(category="bucket"), ["bucket", "bowl", "drawer"]),
    (dict(category="bowl", color="mauve"), ["mauve", "red"]),
    (dict(category="bowl", size={"radius": -0.1}), ["radius", "-0.1", "positive"]),
    (dict(category="bowl", size={"diameter": 0.1}), ["diameter", "radius", "wall"]),
    (dict(category="bowl", size={"wall": 0.05}), ["wall"]),
    (dict(category="bowl", mass=0), ["mass", "static"]),
    (dict(category="bowl", scale=float("nan")), ["scale"]),
    (dict(category="mesh"), ["mesh_path"]),
    (dict(category="mesh", mesh_path="/nonexistent/part.obj"), ["/nonexistent/part.obj", "does not exist"]),
    (dict(category="mesh", mesh_path="/tmp/part.txt"), [".txt", ".obj", ".stl"]),
    (dict(category="bowl", collision="concave"), ["concave", "static"]),
    (dict(category="bowl", collision="magic"), ["magic", "vhacd"]),
])
def test_bad_input_says_what_was_wrong_and_what_is_allowed(kwargs, words):
    kwargs = {"name": "x", "color": "red", **kwargs}
    with pytest.raises(ValueError) as err:
        ObjectSpec(**kwargs)
    for word in words:
        assert word in str(err.value), (word, str(err.value))


def test_from_dict_rejects_unknown_keys_and_bad_positions(client):
    with pytest.raises(ValueError, match="radius_cm"):
        ObjectSpec.from_dict({"name": "b", "category": "bowl", "radius_cm": 8})
    with pytest.raises(ValueError, match="category"):
        ObjectSpec.from_dict({"name": "b"})
    with pytest.raises(ValueError, match="position"):
        spawn(client, ObjectSpec("b", "bowl"), [0.1, float("nan"), 0])


@pytest.mark.parametrize("category", sorted(CATEGORY_TABLE))
def test_keypoints_lie_on_or_in_the_object(category):
    spec = ObjectSpec(category, category, "red")
    mesh = object_mesh(spec)
    lo, hi = mesh.bounds
    kps = keypoints(spec)
    assert {"top"} <= set(kps)
    for name, point in kps.items():
        assert point.shape == (3,)
        assert np.all(point >= lo - 1e-3) and np.all(point <= hi + 1e-3), (name, point)
    for name in ("rim", "handle"):
        if name in kps:  # grasp points sit on the part the fingers close on
            _, dist, _ = trimesh.proximity.closest_point(mesh, kps[name][None])
            inside = any(part.contains(kps[name][None])[0] for part in mesh.split(only_watertight=False))
            assert inside or dist[0] < 0.003, (name, dist)
