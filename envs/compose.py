"""Scene composition in code: vessel(s) + harbour → one MuJoCo model.

Why: suite variants (another harbour, another berth, several hulls for the
batched env, disturbances) are generated from data, not copied XML. Models are
built with ``mujoco.MjSpec`` and stepped with raw ``mujoco`` (dm_control's
``Physics.step()`` costs ~2.5× a raw ``mj_step``).

Names in the built model
------------------------
* Hulls: with ``n_hulls == 1`` the vessel's own names are kept (``hull``,
  ``x``, ``y``, ``yaw``, ``port_thrust`` …); with ``n_hulls > 1`` every
  vessel element of copy i is prefixed ``hull<i>/`` (``hull0/hull``,
  ``hull1/port_thrust`` …). :func:`hull_prefix` is the one rule. Every copy's
  joints live in a frame at the world origin, so each hull's (x, y, yaw)
  qpos is its world pose. For n > 1 one combined keyframe ``home`` holds
  every copy's own ``home``.
* Harbour (never prefixed): static body ``harbour``; geoms and meshes
  ``obstacle_<k>`` (k = 0 … P-1, row k of ``Harbour.pieces`` and
  ``Harbour.piece_circles``), default class ``obstacle``; visual plane
  ``water``; site ``berth`` (x axis along ψ_berth); cameras ``map``
  (top-down) and ``follow`` (``mode=trackcom`` inside each hull body:
  ``follow`` or ``hull<i>/follow``); lights ``sun``, ``sky``.
* Custom numerics: ``berth_pose`` (x, y, ψ), ``water_bounds`` (xmin, ymin,
  xmax, ymax), ``start_radius`` (m); in composed models also ``current`` and
  ``wind`` (speed m/s, direction rad), stored verbatim for the hydrodynamics
  (their convention is defined there; compose does not interpret them).

Contacts: hull geoms have contype=1, conaffinity=0 (vessel.xml); obstacles
contype=0, conaffinity=1. MuJoCo collides two geoms when
``(contype1 & conaffinity2) | (contype2 & conaffinity1)``, so hull-quay pairs
collide and hull-hull and quay-quay pairs never do.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import math
from pathlib import Path
from typing import Any, Sequence

import mujoco
import numpy as np

from common.io import write_atomic
from envs import plugin
from envs.harbour import HARBOURS, Harbour, get_harbour

__all__ = [
    "get_harbour",
    "obstacle_bounding_circles",
    "XML_DIR",
    "VESSEL_XML",
    "OBSTACLE_RGBA",
    "hull_prefix",
    "add_harbour",
    "build_spec",
    "build_scene",
    "compile_spec",
    "obstacle_geom_ids",
    "harbour_mjcf",
    "scene_mjcf",
    "write_models",
    "generated_files",
    "COMMITTED_HARBOURS",
]

XML_DIR = Path(__file__).resolve().parents[1] / "models" / "xml"
VESSEL_XML = XML_DIR / "vessel.xml"

OBSTACLE_RGBA = (0.62, 0.58, 0.52, 1.0)  # concrete-grey quay
WATER_RGBA = (0.16, 0.36, 0.52, 1.0)
QUAY_SPECULAR = 0.05  # matte concrete; MuJoCo's default 0.5 washes the map out
WATER_SPECULAR = 0.2
SUN_DIFFUSE = (0.55, 0.55, 0.55)  # plus MuJoCo's headlight (0.4 diffuse, 0.1 ambient)
SKY_DIFFUSE = (0.2, 0.2, 0.22)
MAX_HULLS = 4096
MAP_FOVY = 45.0  # deg, perspective; MuJoCo 4.0 rejects orthographic extents > 180
MAP_ASPECT = 1.0  # fit the bounds in any image at least as wide as tall (the env renders 480×480)
# Chase camera: trackcom keeps a fixed world-frame offset from the hull's CoM.
FOLLOW_POS = (0.0, -70.0, 70.0)  # m, south of and above the hull
FOLLOW_XYAXES = (1.0, 0.0, 0.0, 0.0, 1.0, 1.0)  # looks north and 45° down

_ALLOWED_KWARGS = ("harbour", "n_hulls", "berth", "timestep", "current", "wind", "vessel_xml", "follow_camera",
                   "hydrodynamics_plugin", "contact_sensors")


def hull_prefix(i: int, n: int) -> str:
    """Name prefix of hull copy i of n: '' when n == 1, else 'hull<i>/'."""
    if not (isinstance(n, (int, np.integer)) and 1 <= n <= MAX_HULLS):
        raise ValueError(f"n_hulls must be an int in [1, {MAX_HULLS}], got {n!r}")
    if not (isinstance(i, (int, np.integer)) and 0 <= i < n):
        raise ValueError(f"hull index must be an int in [0, {n - 1}], got {i!r}")
    return "" if n == 1 else f"hull{int(i)}/"


# --------------------------------------------------------------------------
# Geometry shared by the MjSpec path and the XML text path
# --------------------------------------------------------------------------


def _prism_vertices(h: Harbour, k: int) -> np.ndarray:
    """(2n, 3) vertices of piece k extruded from z_bottom to z_top (m).

    No faces are given: MuJoCo takes the convex hull of the vertices, which
    for a convex piece is exactly the prism.
    """
    v = np.asarray(h.pieces[k].vertices, dtype=float)
    lo = np.column_stack([v, np.full(len(v), h.z_bottom)])
    hi = np.column_stack([v, np.full(len(v), h.z_top)])
    return np.vstack([lo, hi])


def _yaw_quat(psi: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi))


def _map_camera_pos(h: Harbour) -> tuple[float, float, float]:
    """Height (m) at which a straight-down 45° camera sees all of the bounds."""
    xmin, ymin, xmax, ymax = h.bounds
    t = math.tan(math.radians(MAP_FOVY) / 2)
    height = 1.05 * max((ymax - ymin) / 2 / t, (xmax - xmin) / 2 / (MAP_ASPECT * t))
    return (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), round(height, 1))


def _water_plane(h: Harbour) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    xmin, ymin, xmax, ymax = h.bounds
    pos = (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0)
    size = (0.5 * (xmax - xmin), 0.5 * (ymax - ymin), 10.0)  # 3rd: grid spacing (render only)
    return pos, size


def _sun_dir() -> tuple[float, float, float]:
    d = np.array([0.3, 0.2, -1.0])
    d /= np.linalg.norm(d)
    return tuple(float(round(x, 6)) for x in d)


def _numerics(h: Harbour) -> list[tuple[str, list[float]]]:
    b = h.berth
    return [
        ("berth_pose", [b.x, b.y, b.psi]),
        ("water_bounds", list(h.bounds)),
        ("start_radius", [h.start_radius]),
    ]


# --------------------------------------------------------------------------
# MjSpec path
# --------------------------------------------------------------------------


def add_harbour(spec: mujoco.MjSpec, harbour: Harbour | str = "trondheim", *, lights: bool = True,
                map_camera: bool = True) -> mujoco.MjsBody:
    """Add the harbour's meshes, static body, berth site, water, camera and lights to spec."""
    h = get_harbour(harbour)
    cls = spec.find_default("obstacle")
    if cls is None:
        cls = spec.add_default("obstacle", spec.default)
        cls.geom.contype = 0
        cls.geom.conaffinity = 1
        cls.geom.condim = 3
        cls.geom.rgba = list(OBSTACLE_RGBA)
        cls.geom.group = 0
    if not any(mat.name == "harbour_quay" for mat in spec.materials):
        spec.add_material(name="harbour_quay", rgba=list(OBSTACLE_RGBA), specular=QUAY_SPECULAR,
                          shininess=0.1)
        spec.add_material(name="harbour_water", rgba=list(WATER_RGBA), specular=WATER_SPECULAR,
                          shininess=0.3)
    cls.geom.material = "harbour_quay"
    body = spec.worldbody.add_body(name="harbour")
    for k in range(len(h.pieces)):
        spec.add_mesh(name=f"obstacle_{k}", uservert=_prism_vertices(h, k).ravel().tolist())
        body.add_geom(default=cls, name=f"obstacle_{k}", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=f"obstacle_{k}")
    pos, size = _water_plane(h)
    body.add_geom(name="water", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=list(pos), size=list(size),
                  contype=0, conaffinity=0, material="harbour_water", group=1)
    b = h.berth
    body.add_site(name="berth", pos=[b.x, b.y, 0.0], quat=list(_yaw_quat(b.psi)),
                  size=[2.0, 0.0, 0.0], rgba=[1.0, 0.85, 0.0, 1.0])
    if map_camera:
        spec.worldbody.add_camera(name="map", pos=list(_map_camera_pos(h)), fovy=MAP_FOVY)
    if lights:
        sun = spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 2000.0], dir=list(_sun_dir()),
                                       diffuse=list(SUN_DIFFUSE), specular=[0.1, 0.1, 0.1], castshadow=False)
        sun.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        sky = spec.worldbody.add_light(name="sky", pos=[0.0, 0.0, 2000.0], dir=[0.0, 0.0, -1.0],
                                       diffuse=list(SKY_DIFFUSE), specular=[0.0, 0.0, 0.0], castshadow=False)
        sky.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    for name, data in _numerics(h):
        spec.add_numeric(name=name, data=[float(x) for x in data])
    return body


def _copy_struct(dst: Any, src: Any, skip: Sequence[str] = ()) -> None:
    """Copy every settable public field of an MjSpec struct (option, visual…)."""
    for attr in dir(src):
        if attr.startswith("_") or attr in skip:
            continue
        val = getattr(src, attr)
        if callable(val):
            continue
        try:
            setattr(dst, attr, val)
        except (AttributeError, TypeError):
            sub = getattr(dst, attr, None)
            if sub is not None and not isinstance(val, (int, float, str, bytes, np.ndarray)):
                _copy_struct(sub, val)


def _add_follow_camera(vessel: mujoco.MjSpec) -> None:
    body = vessel.body("hull")
    if body is None:
        raise ValueError("vessel model has no body named 'hull'")
    if any(c.name == "follow" for c in body.cameras):
        return
    cam = body.add_camera(name="follow", pos=list(FOLLOW_POS), xyaxes=list(FOLLOW_XYAXES))
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM


def _check_pair(name: str, value: Any) -> list[float]:
    try:
        v = [float(x) for x in value]
    except TypeError:
        v = []
    if len(v) != 2 or not all(math.isfinite(x) for x in v) or v[0] < 0:
        raise ValueError(f"{name} must be (speed >= 0 m/s, direction rad), two finite numbers, got {value!r}")
    return v


_CALLBACKS = ("passive", "control", "contactfilter", "sensor", "time", "act_dyn", "act_gain", "act_bias")


@contextlib.contextmanager
def _callbacks_suspended():
    """Clear MuJoCo's process-global callbacks while compiling.

    Measured with mujoco 4.0.1: with any Python ``mjcb_passive`` set (even
    ``lambda m, d: None``), ``MjSpec.compile()`` and ``MjModel.from_xml_*`` fail
    with "engine error: Python exception raised" (compilation runs the
    callback on a model Python cannot wrap). A live env's hydrodynamics
    callback would otherwise break every later build.
    """
    saved = {n: getattr(mujoco, f"get_mjcb_{n}")() for n in _CALLBACKS}
    try:
        for n, cb in saved.items():
            if cb is not None:
                getattr(mujoco, f"set_mjcb_{n}")(None)
        yield
    finally:
        for n, cb in saved.items():
            if cb is not None:
                getattr(mujoco, f"set_mjcb_{n}")(cb)


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """``spec.compile()`` with global callbacks suspended (see :func:`_callbacks_suspended`)."""
    with _callbacks_suspended():
        return spec.compile()


def _combine_home_keys(spec: mujoco.MjSpec, n: int) -> None:
    """Merge the per-copy 'hull<i>/home' keyframes into one 'home'."""
    keys = {k.name: k for k in spec.keys}
    if not all(f"hull{i}/home" in keys for i in range(n)):
        return
    model = compile_spec(spec)
    qpos = model.qpos0.copy()
    qvel = np.zeros(model.nv)
    ctrl = np.zeros(model.nu)
    act = np.zeros(model.na)
    for i in range(n):
        pre = hull_prefix(i, n)
        key = model.key(f"{pre}home")
        for j in range(model.njnt):
            if model.joint(j).name.startswith(pre):
                qa, da = model.jnt_qposadr[j], model.jnt_dofadr[j]
                nq = {0: 7, 1: 4, 2: 1, 3: 1}[int(model.jnt_type[j])]
                nd = {0: 6, 1: 3, 2: 1, 3: 1}[int(model.jnt_type[j])]
                qpos[qa:qa + nq] = key.qpos[qa:qa + nq]
                qvel[da:da + nd] = key.qvel[da:da + nd]
        for a in range(model.nu):
            if model.actuator(a).name.startswith(pre):
                ctrl[a] = key.ctrl[a]
                adr, num = model.actuator_actadr[a], model.actuator_actnum[a]
                if adr >= 0:
                    act[adr:adr + num] = key.act[adr:adr + num]
    for i in range(n):
        spec.delete(keys[f"hull{i}/home"])
    spec.add_key(name="home", qpos=qpos.tolist(), qvel=qvel.tolist(), ctrl=ctrl.tolist(), act=act.tolist())


def build_spec(harbour: Harbour | str = "trondheim", n_hulls: int = 1, **kwargs: Any) -> mujoco.MjSpec:
    """The scene as an (uncompiled) MjSpec; arguments as :func:`build_scene`."""
    unknown = sorted(set(kwargs) - set(_ALLOWED_KWARGS))
    if unknown:
        raise ValueError(f"unknown argument(s) {unknown}; allowed: {list(_ALLOWED_KWARGS)}")
    berth = kwargs.get("berth")
    timestep = kwargs.get("timestep")
    current = _check_pair("current", kwargs.get("current", (0.0, 0.0)))
    wind = _check_pair("wind", kwargs.get("wind", (0.0, 0.0)))
    vessel_xml = Path(kwargs.get("vessel_xml") or VESSEL_XML)
    follow = bool(kwargs.get("follow_camera", True))
    with_plugin = kwargs.get("hydrodynamics_plugin", False)
    if not isinstance(with_plugin, bool):
        raise ValueError(f"hydrodynamics_plugin must be True or False, got {with_plugin!r}")
    if with_plugin:
        plugin.require()
    contact_sensors = kwargs.get("contact_sensors", False)
    if not isinstance(contact_sensors, bool):
        raise ValueError(f"contact_sensors must be True or False, got {contact_sensors!r}")

    h = get_harbour(harbour)
    if berth is not None:
        if isinstance(berth, str):
            names = [b.name for b in h.berths]
            if berth not in names:
                raise ValueError(f"unknown berth {berth!r} for harbour {h.name!r}; allowed: {names} or an index")
            berth = names.index(berth)
        h = h.with_berth(berth)
    hull_prefix(0, n_hulls)  # validates n_hulls
    if timestep is not None:
        if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and 0 < timestep <= 1.0):
            raise ValueError(f"timestep must be a number in (0, 1] s, got {timestep!r}")
    if not vessel_xml.is_file():
        raise ValueError(f"vessel model not found: {vessel_xml}")

    def load_vessel() -> mujoco.MjSpec:
        v = mujoco.MjSpec.from_file(str(vessel_xml))
        if follow:
            _add_follow_camera(v)
        return v

    if n_hulls == 1:
        spec = load_vessel()
    else:
        first = load_vessel()
        spec = mujoco.MjSpec()
        _copy_struct(spec.option, first.option)
        _copy_struct(spec.visual, first.visual)
        _copy_struct(spec.stat, first.stat)
        _copy_struct(spec.compiler, first.compiler)
        for attr in dir(first):
            if attr.startswith("nuser_"):
                setattr(spec, attr, getattr(first, attr))
        for i in range(n_hulls):
            frame = spec.worldbody.add_frame(pos=[0.0, 0.0, 0.0])
            spec.attach(first if i == 0 else load_vessel(), prefix=hull_prefix(i, n_hulls), frame=frame)
        _combine_home_keys(spec, n_hulls)
    spec.modelname = f"dockbench_{h.name}" + ("" if n_hulls == 1 else f"_x{n_hulls}")
    if timestep is not None:
        spec.option.timestep = float(timestep)
    add_harbour(spec, h)
    spec.add_numeric(name="current", data=current)
    spec.add_numeric(name="wind", data=wind)
    if with_plugin:
        plugin.add_instances(spec, [hull_prefix(i, n_hulls) for i in range(n_hulls)],
                             current_speed=current[0], current_direction=current[1],
                             wind_speed=wind[0], wind_direction=wind[1])
    if contact_sensors:
        _add_contact_sensors(spec, n_hulls)
    return spec


def _add_contact_sensors(spec: mujoco.MjSpec, n_hulls: int) -> None:
    """One ``<contact>`` sensor per hull, ``<prefix>contact``: the number of contacts of the hull
    geom (``data="found"``), computed with the positions (sensor stage POS), so that a program
    which sees only sensordata after each ``mj_step`` (``mujoco.batch``'s rollout) sees which
    hulls touched. Hull geoms collide with obstacles only (contype 1, conaffinity 0, and
    obstacles the reverse), so any contact is a contact with an obstacle."""
    for i in range(n_hulls):
        p = hull_prefix(i, n_hulls)
        spec.add_sensor(name=p + "contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=p + "hull",
                        intprm=[1, 0, 1])  # data "found", reduce none, num 1


# Composing a scene (n hull copies attached to one spec, their keyframes merged, the harbour's
# meshes added) costs 50-90 ms a model, and rollouts, start draws and evaluations build the same
# few scenes again and again. build_scene keeps the last compiled models by their arguments and
# hands out copies (mj_copyModel, under 1 ms): callers edit their model (envs.vessel writes the
# actuator parameters), and a copy has the same bits as a fresh compile.
_SCENES: "collections.OrderedDict[tuple, tuple[Harbour, mujoco.MjModel]]" = collections.OrderedDict()
_SCENES_KEPT = 16


def _scene_key(harbour, n_hulls, kwargs: dict) -> tuple | None:
    """Cache key of build_scene's arguments, or None when they cannot key it (then no cache).
    A Harbour object keys by identity (the cache keeps it alive, so its id is not reused); the
    vessel file by path, size and modification time."""
    try:
        h = get_harbour(harbour)
    except ValueError:
        return None
    vessel = Path(kwargs.get("vessel_xml") or VESSEL_XML)
    try:
        st = vessel.stat()
    except OSError:
        return None
    # The type too: True and 1 hash alike, and a cached True must not let a 1 past the checks.
    rest = tuple(sorted((k, type(v).__name__, tuple(v) if isinstance(v, (list, tuple)) else v)
                        for k, v in kwargs.items() if k != "vessel_xml"))
    key = (id(h), n_hulls, str(vessel.resolve()), st.st_size, st.st_mtime_ns, rest)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def build_scene(harbour: Harbour | str = "trondheim", n_hulls: int = 1, **kwargs: Any) -> mujoco.MjModel:
    """Compile vessel(s) + harbour into an MjModel (a new model each call; the last few
    compiled scenes are kept and copied, see ``_SCENES``).

    Args:
        harbour: a :class:`~envs.harbour.Harbour` or a registry name
            (``"trondheim"``, ``"basin"``).
        n_hulls: number of vessel copies (1 … 4096); names per :func:`hull_prefix`.
        berth: active berth, index or name (default: the harbour's own).
        timestep: physics step in s, (0, 1]; default: vessel.xml's option.
        current, wind: (speed m/s ≥ 0, direction rad), stored as numerics.
        vessel_xml: path of the vessel MJCF (default ``models/xml/vessel.xml``).
        follow_camera: add the ``follow`` trackcom camera to each hull body.
        hydrodynamics_plugin: declare one ``dockbench.hydrodynamics`` plugin instance per hull
            (``envs.plugin``), so that ``mj_step`` applies the water forces, with ``current``
            and ``wind`` as the weather after ``mj_resetData``.
        contact_sensors: add a ``<prefix>contact`` sensor per hull (``_add_contact_sensors``):
            the number of its contacts, in sensordata after every ``mj_step``.

    Raises ValueError (never TypeError) for unknown arguments or bad values.
    """
    key = _scene_key(harbour, n_hulls, kwargs)
    hit = _SCENES.get(key) if key is not None else None
    if hit is None:
        model = compile_spec(build_spec(harbour, n_hulls, **kwargs))
        if key is None:
            return model
        hit = _SCENES[key] = (get_harbour(harbour), model)
        while len(_SCENES) > _SCENES_KEPT:
            _SCENES.popitem(last=False)
    else:
        _SCENES.move_to_end(key)
    return copy.copy(hit[1])


def obstacle_geom_ids(model: mujoco.MjModel) -> np.ndarray:
    """Geom ids of ``obstacle_0, obstacle_1, …`` in k order (int32 array)."""
    ids = []
    k = 0
    while True:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle_{k}")
        if gid < 0:
            break
        ids.append(gid)
        k += 1
    return np.asarray(ids, dtype=np.int32)


def obstacle_bounding_circles(model: mujoco.MjModel, geom_ids: Sequence[int] | None = None
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Smallest xy circles around each obstacle geom: centres (P, 2), radii (P,) in m.

    Computed from the compiled model's own mesh vertices in world coordinates
    (so it holds for any model, e.g. one built from another Harbour); equals
    ``Harbour.piece_circles`` for models built here.
    """
    from envs.geometry import min_enclosing_circle

    ids = obstacle_geom_ids(model) if geom_ids is None else np.asarray(geom_ids, dtype=np.int64)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    centres = np.zeros((len(ids), 2))
    radii = np.zeros(len(ids))
    for row, g in enumerate(ids):
        mesh = int(model.geom_dataid[g])
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or mesh < 0:
            raise ValueError(f"geom {g} is not a mesh; obstacle geoms are meshes")
        adr, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        v = model.mesh_vert[adr:adr + num].astype(np.float64)
        world = data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T
        xy = np.unique(np.round(world[:, :2], 9), axis=0)
        cx, cy, r = min_enclosing_circle(xy)
        centres[row] = (cx, cy)
        radii[row] = r
    return centres, radii


# --------------------------------------------------------------------------
# XML text path (the committed files; a test checks they equal fresh output
# and compile to the same geometry as the MjSpec path)
# --------------------------------------------------------------------------


def _f(x: float) -> str:
    """Compact decimal: up to 9 decimals, no trailing zeros."""
    s = f"{float(x):.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _fs(v) -> str:
    return " ".join(_f(x) for x in v)


def harbour_mjcf(harbour: Harbour | str = "trondheim") -> str:
    """MJCF text of the harbour alone, includable next to vessel.xml.

    Orientations are quaternions and no <compiler> element is written, so
    the file means the same whatever angle unit the including model uses.
    """
    h = get_harbour(harbour)
    b = h.berth
    lines = [
        f'<!-- GENERATED by models/xml/generate.py from envs/harbour.py ({h.name}); do not edit. -->',
        f'<!-- Frame: {h.frame}. -->',
        f'<!-- Source: {h.source}. -->',
        f'<mujoco model="harbour_{h.name}">',
        "  <default>",
        '    <default class="obstacle">',
        f'      <geom contype="0" conaffinity="1" condim="3" group="0" material="harbour_quay"/>',
        "    </default>",
        "  </default>",
        "",
        "  <asset>",
        f'    <material name="harbour_quay" rgba="{_fs(OBSTACLE_RGBA)}" specular="{_f(QUAY_SPECULAR)}" shininess="0.1"/>',
        f'    <material name="harbour_water" rgba="{_fs(WATER_RGBA)}" specular="{_f(WATER_SPECULAR)}" shininess="0.3"/>',
    ]
    for p in h.pieces:
        lines.append(f'    <!-- obstacle_{p.index}: {p.obstacle} ({p.kind}), bounding circle '
                     f'({p.centre[0]:.1f}, {p.centre[1]:.1f}) r {p.radius:.1f} m -->')
        lines.append(f'    <mesh name="obstacle_{p.index}" vertex="{_fs(_prism_vertices(h, p.index).ravel())}"/>')
    pos, size = _water_plane(h)
    lines += [
        "  </asset>",
        "",
        "  <worldbody>",
        f'    <camera name="map" pos="{_fs(_map_camera_pos(h))}" fovy="{_f(MAP_FOVY)}"/>',
        f'    <light name="sun" type="directional" pos="0 0 2000" dir="{_fs(_sun_dir())}" diffuse="{_fs(SUN_DIFFUSE)}" '
        'specular="0.1 0.1 0.1" castshadow="false"/>',
        f'    <light name="sky" type="directional" pos="0 0 2000" dir="0 0 -1" diffuse="{_fs(SKY_DIFFUSE)}" '
        'specular="0 0 0" castshadow="false"/>',
        '    <body name="harbour">',
    ]
    for p in h.pieces:
        lines.append(f'      <geom name="obstacle_{p.index}" class="obstacle" type="mesh" mesh="obstacle_{p.index}"/>')
    lines += [
        f'      <geom name="water" type="plane" pos="{_fs(pos)}" size="{_fs(size)}" contype="0" conaffinity="0" '
        'material="harbour_water" group="1"/>',
        f'      <!-- berth {b.name}: {b.note} -->',
        f'      <site name="berth" pos="{_fs((b.x, b.y, 0.0))}" quat="{_fs(_yaw_quat(b.psi))}" size="2" rgba="1 0.85 0 1"/>',
        "    </body>",
        "  </worldbody>",
        "",
        "  <custom>",
    ]
    for name, data in _numerics(h):
        lines.append(f'    <numeric name="{name}" size="{len(data)}" data="{_fs(data)}"/>')
    lines += ["  </custom>", "</mujoco>", ""]
    return "\n".join(lines)


def scene_mjcf(harbour: Harbour | str = "trondheim") -> str:
    """MJCF text of the default scene: vessel.xml + harbour_<name>.xml + the hull's hydrodynamics.

    The ``dockbench.hydrodynamics`` plugin instance carries the vessel's constants from
    ``envs/vessel.py`` (``plugin.instance_config``) and calm weather; loading the file needs
    the plugin library (``import envs`` loads it, or ``mujoco.mj_loadPluginLibrary``).
    """
    h = get_harbour(harbour)
    config = plugin.instance_config("hull")
    return "\n".join([
        "<!-- GENERATED by models/xml/generate.py; do not edit. The same scene built in code: "
        "envs.compose.build_scene(hydrodynamics_plugin=True). -->",
        f'<mujoco model="dockbench_{h.name}">',
        '  <include file="vessel.xml"/>',
        f'  <include file="harbour_{h.name}.xml"/>',
        "",
        "  <!-- Water forces on the hull inside every mj_step (envs/_plugin/hydrodynamics.c): added-mass",
        "       remainder, its Coriolis share, damping D(nu_r)nu_r, current and wind. Constants from",
        "       envs/vessel.py (Fossen's names and signs); weather = plugin state [current x, y, wind x, y]",
        "       in m/s, world frame, set from current_*/wind_* (speed m/s, direction of travel rad) on reset. -->",
        "  <extension>",
        f'    <plugin plugin="{plugin.NAME}">',
        f'      <instance name="{plugin.instance_name()}">',
        *[f'        <config key="{k}" value="{v}"/>' for k, v in config.items()],
        "      </instance>",
        "    </plugin>",
        "  </extension>",
        "</mujoco>",
        "",
    ])


#: Harbours whose MJCF is committed in models/xml (harbour_<name>.xml); scene.xml uses the first.
COMMITTED_HARBOURS = ("trondheim", "vagen")


def generated_files() -> dict[str, str]:
    """File name → text of every generated file of models/xml."""
    out = {f"harbour_{name}.xml": harbour_mjcf(HARBOURS[name]) for name in COMMITTED_HARBOURS}
    out["scene.xml"] = scene_mjcf(HARBOURS[COMMITTED_HARBOURS[0]])
    return out


def write_models(directory: Path | str = XML_DIR) -> list[Path]:
    """Write the generated files (``generated_files``: the harbours and scene.xml) atomically into directory."""
    d = Path(directory)
    out = []
    for name, text in generated_files().items():
        write_atomic(d / name, text.encode("utf-8"))
        out.append(d / name)
    return out
