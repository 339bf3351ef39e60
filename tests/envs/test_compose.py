"""Scene composition: generated XML, names, contacts, berth, distance cross-check.

The distance cross-check is independent: MuJoCo's ``mj_geomDistance`` (GJK on
the compiled float32 meshes) against exact 2-D polygon distance computed in
NumPy from the hull's own mesh vertices (convex hull by scipy) and the
Harbour data. Both shapes are vertical prisms whose z ranges overlap, so the
3-D distance equals the 2-D one. Tolerance 1e-4 m: MuJoCo stores mesh
vertices as float32 (~4e-5 m at 700 m from the origin).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from envs import compose, harbour
from envs.geometry import convex_polygon_distance
from envs.harbour import BASIN, TRONDHEIM, VAGEN
from envs.plotting import GUNNERUS_OUTLINE

G = mujoco.mjtObj.mjOBJ_GEOM
DIST_TOL = 1e-4  # m


@pytest.fixture(scope="module")
def scene():
    return compose.build_scene()


def _id(m, obj, name):
    i = mujoco.mj_name2id(m, obj, name)
    assert i >= 0, f"missing {obj.name} {name!r}"
    return i


def place(m, d, poses, n=1):
    """Put hull i at poses[i] = (x, y, ψ); refresh poses and contacts."""
    d.qpos[:] = m.qpos0
    for i, (x, y, psi) in enumerate(poses):
        p = compose.hull_prefix(i, n)
        for j, v in zip(("x", "y", "yaw"), (x, y, psi)):
            d.qpos[m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, p + j)]] = v
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)


def hull_polygon(m, d, geom):
    mid = m.geom_dataid[geom]
    v = m.mesh_vert[m.mesh_vertadr[mid]: m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(float)
    w = d.geom_xpos[geom] + v @ d.geom_xmat[geom].reshape(3, 3).T
    xy = w[:, :2]
    return xy[ConvexHull(xy).vertices]


# ---- generated files ------------------------------------------------------------

def test_committed_xml_equals_generated():
    assert (compose.XML_DIR / "harbour_trondheim.xml").read_text(encoding="utf-8") == compose.harbour_mjcf("trondheim")
    assert (compose.XML_DIR / "scene.xml").read_text(encoding="utf-8") == compose.scene_mjcf("trondheim")
    generated = compose.generated_files()
    assert {"harbour_trondheim.xml", "harbour_vagen.xml", "scene.xml"} <= set(generated)
    for name, text in generated.items():
        assert (compose.XML_DIR / name).read_text(encoding="utf-8") == text, name


def test_held_out_harbour_xml_compiles_to_the_code_built_geometry():
    """harbour_vagen.xml beside vessel.xml compiles to the obstacles and berth of build_scene("vagen")."""
    xml = (f'<mujoco><include file="{compose.VESSEL_XML}"/>'
           f'<include file="{compose.XML_DIR / "harbour_vagen.xml"}"/></mujoco>')
    mx = mujoco.MjModel.from_xml_string(xml)
    mc = compose.build_scene("vagen")
    ids_x, ids_c = compose.obstacle_geom_ids(mx), compose.obstacle_geom_ids(mc)
    assert len(ids_x) == len(ids_c) == len(VAGEN.pieces)
    for gx, gc in zip(ids_x, ids_c):
        np.testing.assert_allclose(mx.geom_aabb[gx], mc.geom_aabb[gc], atol=1e-6)
    np.testing.assert_allclose(mx.numeric("berth_pose").data, [VAGEN.berth.x, VAGEN.berth.y, VAGEN.berth.psi])


def test_scene_xml_compiles_and_matches_code_built_scene(scene):
    mx = mujoco.MjModel.from_xml_path(str(compose.XML_DIR / "scene.xml"))
    ids_x, ids_c = compose.obstacle_geom_ids(mx), compose.obstacle_geom_ids(scene)
    assert len(ids_x) == len(ids_c) == len(TRONDHEIM.pieces)
    for gx, gc in zip(ids_x, ids_c):
        assert mx.geom(gx).name == scene.geom(gc).name
        np.testing.assert_allclose(mx.geom_pos[gx], scene.geom_pos[gc], atol=1e-6)
        np.testing.assert_allclose(mx.geom_aabb[gx], scene.geom_aabb[gc], atol=1e-6)
        assert (mx.geom_contype[gx], mx.geom_conaffinity[gx]) == (0, 1)
    for name in ("berth",):
        s1, s2 = _id(mx, mujoco.mjtObj.mjOBJ_SITE, name), _id(scene, mujoco.mjtObj.mjOBJ_SITE, name)
        np.testing.assert_allclose(mx.site_pos[s1], scene.site_pos[s2], atol=1e-9)
        np.testing.assert_allclose(mx.site_quat[s1], scene.site_quat[s2], atol=1e-9)
    assert mx.nq == scene.nq and mx.nu == scene.nu
    assert mx.opt.timestep == scene.opt.timestep


def test_named_elements_exist(scene):
    m = scene
    for obj, names in [
        (mujoco.mjtObj.mjOBJ_BODY, ["world", "hull", "harbour", "port_azimuth", "starboard_azimuth"]),
        (mujoco.mjtObj.mjOBJ_JOINT, ["x", "y", "yaw"]),
        (G, ["hull", "water"] + [f"obstacle_{k}" for k in range(len(TRONDHEIM.pieces))]),
        (mujoco.mjtObj.mjOBJ_MESH, [f"obstacle_{k}" for k in range(len(TRONDHEIM.pieces))]),
        (mujoco.mjtObj.mjOBJ_SITE, ["berth", "cg", "port_thruster", "starboard_thruster", "bow_thruster"]),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, ["port_thrust", "starboard_thrust", "bow_thrust", "port_slew", "starboard_slew"]),
        (mujoco.mjtObj.mjOBJ_CAMERA, ["map", "follow"]),
        (mujoco.mjtObj.mjOBJ_LIGHT, ["sun", "sky"]),
        (mujoco.mjtObj.mjOBJ_KEY, ["home"]),
        (mujoco.mjtObj.mjOBJ_NUMERIC, ["berth_pose", "water_bounds", "start_radius", "current", "wind"]),
    ]:
        for n in names:
            _id(m, obj, n)
    harbour_body = _id(m, mujoco.mjtObj.mjOBJ_BODY, "harbour")
    assert len(compose.obstacle_geom_ids(m)) > 0
    for g in compose.obstacle_geom_ids(m):
        assert m.geom_bodyid[g] == harbour_body
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    cam = _id(m, mujoco.mjtObj.mjOBJ_CAMERA, "follow")
    assert m.cam_mode[cam] == mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    assert m.cam_bodyid[cam] == _id(m, mujoco.mjtObj.mjOBJ_BODY, "hull")
    np.testing.assert_allclose(m.numeric("water_bounds").data, TRONDHEIM.bounds)


def test_obstacle_geoms_follow_the_piece_order(scene):
    centres, radii = compose.obstacle_bounding_circles(scene)
    np.testing.assert_allclose(centres, TRONDHEIM.piece_circles[:, :2], atol=DIST_TOL)
    np.testing.assert_allclose(radii, TRONDHEIM.piece_circles[:, 2], atol=DIST_TOL)


def test_berth_site_pose_equals_harbour_data():
    for h, berth in [(TRONDHEIM, 0), (TRONDHEIM, 1), (TRONDHEIM, 2), (TRONDHEIM, 3), (TRONDHEIM, 4), (BASIN, 1),
                     (VAGEN, 0), (VAGEN, 1)]:
        m = compose.build_scene(h, berth=berth)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        b = h.berths[berth]
        s = _id(m, mujoco.mjtObj.mjOBJ_SITE, "berth")
        np.testing.assert_allclose(d.site_xpos[s], [b.x, b.y, 0.0], atol=1e-9)
        xaxis = d.site_xmat[s].reshape(3, 3)[:, 0]
        np.testing.assert_allclose(xaxis, [math.cos(b.psi), math.sin(b.psi), 0.0], atol=1e-9)
        np.testing.assert_allclose(m.numeric("berth_pose").data, [b.x, b.y, b.psi])


def test_plot_outline_matches_the_hull_mesh(scene):
    d = mujoco.MjData(scene)
    place(scene, d, [(0.0, 0.0, 0.0)])
    poly = hull_polygon(scene, d, _id(scene, G, "hull"))
    assert convex_polygon_distance(poly, GUNNERUS_OUTLINE) == 0.0
    for q in GUNNERUS_OUTLINE:  # same vertex set
        assert np.min(np.linalg.norm(poly - q, axis=1)) < 1e-4


# ---- contacts ------------------------------------------------------------------

def test_hull_quay_contact_and_open_water(scene):
    m, d = scene, mujoco.MjData(scene)
    hull = _id(m, G, "hull")
    obstacles = set(compose.obstacle_geom_ids(m).tolist())

    def hull_obstacle_contacts():
        return sum(1 for c in d.contact[: d.ncon]
                   if {int(c.geom[0]), int(c.geom[1])} & {hull} and {int(c.geom[0]), int(c.geom[1])} & obstacles)

    face = -harbour.BERTH_STANDOFF  # y of the Brattørkaia face
    place(m, d, [(0.0, face + 4.8 - 2.3, 0.0)])  # 2.3 m into the Brattørkaia face
    assert hull_obstacle_contacts() > 0
    place(m, d, [(0.0, face + 4.8 + 0.3, 0.0)])  # 0.3 m off it
    assert d.ncon == 0
    place(m, d, [(-260.0, 50.0, 0.3)])  # on Pir 1
    assert hull_obstacle_contacts() > 0
    for pose in [(0.0, 0.0, 0.0), (0.0, 200.0, 1.0), (-400.0, 300.0, -2.0)]:  # moored, open water
        place(m, d, [pose])
        assert d.ncon == 0, pose


def test_docking_tolerance_box_never_touches_the_quay(scene):
    """Every pose that counts as docked (envs.task tolerances) is clear of the quay,
    by MuJoCo's own distance query: the berth's standoff was chosen for this
    (envs.harbour.BERTH_STANDOFF). The worst pose is 3 m towards the quay at +10°
    (the transom swings in): 2.26 m clear; 2.5 m further in it touches."""
    from envs.task import DockingTask
    task = DockingTask()
    m, d = scene, mujoco.MjData(scene)
    hull = _id(m, G, "hull")
    obstacles = compose.obstacle_geom_ids(m)
    fromto = np.zeros(6)

    def clearance(pose):
        place(m, d, [pose])
        return min(mujoco.mj_geomDistance(m, d, hull, int(g), 50.0, fromto) for g in obstacles)

    r, h = task.position_tolerance, task.heading_tolerance
    worst = min(clearance((r * np.cos(b), r * np.sin(b), psi))
                for b in np.linspace(0.0, 2 * np.pi, 37) for psi in np.linspace(-h, h, 5))
    assert 1.0 < worst < 3.0
    assert clearance((0.0, -r, h)) == pytest.approx(worst, abs=1e-6)
    place(m, d, [(0.0, -r - 2.5, h)])
    assert d.ncon > 0


def test_hulls_never_touch_each_other():
    m = compose.build_scene(n_hulls=3)
    d = mujoco.MjData(m)
    place(m, d, [(0.0, 200.0, 0.0), (5.0, 201.0, 0.5), (0.0, 200.0, 3.0)], n=3)  # overlapping
    assert d.ncon == 0
    place(m, d, [(0.0, -harbour.BERTH_STANDOFF + 2.5, 0.0), (0.0, 200.0, 0.0), (0.0, 200.0, 0.0)], n=3)  # hull0 into the quay
    hull0 = _id(m, G, "hull0/hull")
    assert d.ncon > 0 and all(hull0 in (int(c.geom[0]), int(c.geom[1])) for c in d.contact[: d.ncon])


def test_multi_hull_names_and_home_key():
    m = compose.build_scene(n_hulls=2)
    assert compose.hull_prefix(0, 1) == "" and compose.hull_prefix(1, 2) == "hull1/"
    O = mujoco.mjtObj
    for p in ("hull0/", "hull1/"):
        for obj, n in [(O.mjOBJ_GEOM, "hull"), (O.mjOBJ_BODY, "hull"), (O.mjOBJ_JOINT, "x"), (O.mjOBJ_JOINT, "y"),
                       (O.mjOBJ_JOINT, "yaw"), (O.mjOBJ_ACTUATOR, "port_thrust"), (O.mjOBJ_ACTUATOR, "bow_thrust"),
                       (O.mjOBJ_CAMERA, "follow"), (O.mjOBJ_SITE, "cg")]:
            _id(m, obj, p + n)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hull") < 0
    _id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    assert m.nkey == 1 and m.nq == 2 * compose.build_scene().nq
    m1 = compose.build_scene()
    for f in ("timestep", "integrator", "gravity", "cone", "solver", "iterations", "tolerance"):
        np.testing.assert_array_equal(getattr(m.opt, f), getattr(m1.opt, f))
    # each copy carries the same inertia and actuators as the single hull
    b1, b2 = _id(m1, mujoco.mjtObj.mjOBJ_BODY, "hull"), _id(m, mujoco.mjtObj.mjOBJ_BODY, "hull1/hull")
    assert m.body_subtreemass[b2] == pytest.approx(m1.body_subtreemass[b1])
    np.testing.assert_allclose(m.actuator_gainprm[m.nu // 2:], m1.actuator_gainprm)


# ---- distance cross-check -----------------------------------------------------

@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.0, 30.0, 0.3), (-200.0, 200.0, 1.0), (100.0, 60.0, -2.0),
                                  (-260.0, 150.0, 0.5), (520.0, 40.0, 2.2), (640.0, 60.0, math.pi)])
def test_geom_distance_matches_polygon_distance(scene, pose):
    m, d = scene, mujoco.MjData(scene)
    place(m, d, [pose])
    hull = _id(m, G, "hull")
    poly = hull_polygon(m, d, hull)
    fromto = np.zeros(6)
    ids = compose.obstacle_geom_ids(m)
    assert len(ids) == len(TRONDHEIM.pieces) > 0  # zip below pairs every piece with its geom
    for piece, g in zip(TRONDHEIM.pieces, ids):
        dm = mujoco.mj_geomDistance(m, d, hull, int(g), 1e4, fromto)
        dn = convex_polygon_distance(poly, piece.vertices)
        assert dm == pytest.approx(dn, abs=DIST_TOL), (pose, piece.index)


# ---- variants and bad input -------------------------------------------------

def test_variants_and_passthrough():
    mb = compose.build_scene("basin", timestep=0.02, current=(0.5, 1.0), wind=(10.0, -2.0))
    assert len(compose.obstacle_geom_ids(mb)) == len(BASIN.pieces)
    assert mb.opt.timestep == 0.02
    np.testing.assert_allclose(mb.numeric("current").data, [0.5, 1.0])
    np.testing.assert_allclose(mb.numeric("wind").data, [10.0, -2.0])
    mt = compose.build_scene(berth="pir2_east")
    s = _id(mt, mujoco.mjtObj.mjOBJ_SITE, "berth")
    assert mt.site_pos[s][0] == pytest.approx(TRONDHEIM.berths[1].x)


@pytest.mark.parametrize("kwargs,match", [
    (dict(harbour="oslo"), r"allowed.*basin.*trondheim"),
    (dict(n_hulls=0), r"\[1, 4096\]"),
    (dict(n_hulls=2.5), r"\[1, 4096\]"),
    (dict(timestep=-0.01), r"\(0, 1\]"),
    (dict(berth=7), r"\[0, 4\]"),
    (dict(berth="ravnkloa"), r"allowed.*brattorkaia"),
    (dict(current=(-1.0, 0.0)), "speed >= 0"),
    (dict(wind=(1.0,)), "two finite numbers"),
    (dict(colour="red"), r"unknown argument.*allowed"),
])
def test_bad_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        compose.build_scene(**kwargs)


def test_combined_home_key_keeps_each_copy_home(tmp_path):
    text = (compose.VESSEL_XML).read_text(encoding="utf-8")
    assert 'qpos="0 0 0 0 0"' in text
    vx = tmp_path / "vessel.xml"
    vx.write_text(text.replace('qpos="0 0 0 0 0"', 'qpos="10 20 0.5 0.1 -0.1"'), encoding="utf-8")
    m = compose.build_scene(n_hulls=3, vessel_xml=vx)
    key = m.key("home")
    for i in range(3):
        p = compose.hull_prefix(i, 3)
        got = [key.qpos[m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, p + j)]]
               for j in ("x", "y", "yaw", "port_azimuth", "starboard_azimuth")]
        np.testing.assert_allclose(got, [10, 20, 0.5, 0.1, -0.1])


def test_build_works_while_a_python_callback_is_installed():
    """A live env's mjcb_passive must not break later builds (MuJoCo 4.0.1 pitfall)."""
    calls = []

    def cb(m, d):
        calls.append(1)

    previous = mujoco.get_mjcb_passive()  # e.g. the hydrodynamics registry of live envs
    mujoco.set_mjcb_passive(cb)
    try:
        m = compose.build_scene(n_hulls=2)
        assert mujoco.get_mjcb_passive() is cb  # restored after compiling
        d = mujoco.MjData(m)
        mujoco.mj_step(m, d)
        assert calls  # and still active for stepping
    finally:
        mujoco.set_mjcb_passive(previous)


def test_built_scenes_are_cached_as_independent_copies_of_the_same_bits():
    """build_scene keeps compiled scenes and hands out copies: each call's model is its own (a
    caller's edit never reaches the next call) and has the bits of a fresh compile."""

    def model_bytes(m):
        buf = np.zeros(mujoco.mj_sizeModel(m), dtype=np.uint8)
        mujoco.mj_saveModel(m, None, buf)
        return buf.tobytes()

    kw = dict(n_hulls=3, current=(0.4, 1.0), wind=(8.0, -0.5))
    first = compose.build_scene("trondheim", **kw)
    first.actuator_gainprm[0, 0] += 1.0  # a caller's edit
    second = compose.build_scene("trondheim", **kw)
    assert second is not first and second.actuator_gainprm[0, 0] != first.actuator_gainprm[0, 0]
    fresh = compose.compile_spec(compose.build_spec("trondheim", **kw))
    assert model_bytes(second) == model_bytes(fresh)
    other = compose.build_scene("trondheim", n_hulls=3, current=(0.5, 1.0), wind=(8.0, -0.5))
    assert model_bytes(other) != model_bytes(second)  # another argument, another scene
