"""dockbench environments: ``import envs`` registers the AsvDocking ids with gymnasium.

Every variant is a registered id (``VARIANTS``: id → ``DockingConfig`` keyword arguments), grouped
into ``LEVELS`` (``easy``, ``medium``, ``hard``); ``HELD_OUT`` names the ids of the harbour no policy
trains on. The table (settings in full: ``VARIANTS``; sources: ``envs.weather``, ``envs.sensors``,
``envs.faults``, ``models/xml/README.md``):

=============================  =======  ===================================================================
id                             level    what differs from ``AsvDocking-v0``
=============================  =======  ===================================================================
``AsvDocking-v0``              easy     calm water, Trondheim inner harbour, Brattørkaia (the paper's setting)
``AsvDockingCurrent-v0``       easy     0.5 m/s current setting towards the north-east
``AsvDockingWind-v0``          easy     10 m/s wind blowing towards the south-east
``AsvDockingWeather-v0``       medium   per episode: current 0-0.75 m/s and wind 0-10 m/s, any directions,
                                        NORSOK gusts
``AsvDockingSensors-v0``       medium   DGNSS + gyro-compass noise, heading bias, 2-step (0.5 s) delay
``AsvDockingHalfThrust-v0``    medium   one azimuth (drawn per episode) limited to half thrust
``AsvDockingPir1Slip-v0``      medium   berth in the slip on Pir 1's east face (pier to starboard)
``AsvDockingPir2Slip-v0``      hard     berth in the slip on Pir 2's west face (pier to port)
``AsvDockingStorm-v0``         hard     per episode: current 0.75-1.5 m/s and wind 10-20 m/s, any
                                        directions, NORSOK gusts
``AsvDockingStuck-v0``         hard     one azimuth (drawn) stuck at an angle drawn in ±30°
``AsvDockingVagen-v0``         hard     held out: the Vågen inlet harbour, Bryggen berth
``AsvDockingVagenWeather-v0``  hard     held out: Vågen with the medium weather and the sensor model
=============================  =======  ===================================================================

Use ``gymnasium.make("envs:AsvDocking-v0")`` or, after ``import envs``,
``gymnasium.make("AsvDocking-v0")``; ``envs.make_vec(n)`` gives the batched env, and ``envs.dm_docking.load("calm" | "current" |
"wind")`` the same task as a dm_control environment (the same trajectories, to the bit).
"""

import math as _math
import os as _os

# Headless rendering: MuJoCo reads MUJOCO_GL when it is first imported.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "osmesa"
if _os.environ.get("MUJOCO_GL") == "osmesa":
    _os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import gymnasium as _gym  # noqa: E402

from . import plugin as _plugin  # noqa: E402

# The hydrodynamics engine plugin, where it is built (``python -m envs plugin build``): from here
# on, plain mj_step on a model that declares it (models/xml/scene.xml) applies the water forces.
_plugin.load()

from . import sensors as _sensors  # noqa: E402

_ANY = (-_math.pi, _math.pi)  # every direction
_WEATHER = {"current_speed_range": (0.0, 0.75), "current_direction_range": _ANY,
            "wind_speed_range": (0.0, 10.0), "wind_direction_range": _ANY, "wind_gusts": True}
_STORM = {"current_speed_range": (0.75, 1.5), "current_direction_range": _ANY,
          "wind_speed_range": (10.0, 20.0), "wind_direction_range": _ANY, "wind_gusts": True}
# The navigation system of envs.sensors (its table gives the sources); the delay is a design choice.
_SENSORS = {"position_noise": _sensors.POSITION_NOISE, "heading_noise": _sensors.HEADING_NOISE,
            "heading_bias": _sensors.HEADING_BIAS, "velocity_noise": _sensors.VELOCITY_NOISE,
            "yaw_rate_noise": _sensors.YAW_RATE_NOISE, "observation_delay": 2}

VARIANTS = {
    "AsvDocking-v0": {},
    "AsvDockingCurrent-v0": {"current_speed": 0.5, "current_direction": _math.radians(45.0)},
    "AsvDockingWind-v0": {"wind_speed": 10.0, "wind_direction": _math.radians(-45.0)},
    "AsvDockingWeather-v0": dict(_WEATHER),
    "AsvDockingSensors-v0": dict(_SENSORS),
    "AsvDockingHalfThrust-v0": {"actuator_fault": "half_thrust", "fault_azimuth": "random"},
    "AsvDockingPir1Slip-v0": {"berth": "pir1_slip"},
    "AsvDockingPir2Slip-v0": {"berth": "pir2_slip"},
    "AsvDockingStorm-v0": dict(_STORM),
    "AsvDockingStuck-v0": {"actuator_fault": "stuck", "fault_azimuth": "random"},
    "AsvDockingVagen-v0": {"harbour": "vagen"},
    "AsvDockingVagenWeather-v0": {"harbour": "vagen", **_WEATHER, **_SENSORS},
}

LEVELS = {
    "easy": ("AsvDocking-v0", "AsvDockingCurrent-v0", "AsvDockingWind-v0"),
    "medium": ("AsvDockingWeather-v0", "AsvDockingSensors-v0", "AsvDockingHalfThrust-v0", "AsvDockingPir1Slip-v0"),
    # Pir 2's slip has its pier to port: the mirror image of the approach to Brattørkaia (quay to
    # starboard), where every policy here learned, so it asks for more than Pir 1's slip.
    "hard": ("AsvDockingPir2Slip-v0", "AsvDockingStorm-v0", "AsvDockingStuck-v0", "AsvDockingVagen-v0",
             "AsvDockingVagenWeather-v0"),
}

# The held-out task: a harbour layout no policy trains on (agents train on the other ids).
HELD_OUT = ("AsvDockingVagen-v0", "AsvDockingVagenWeather-v0")

for _id, _kwargs in VARIANTS.items():
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point="envs.docking:AsvDockingEnv", kwargs=dict(_kwargs),
                      vector_entry_point="envs.batched:AsvDockingVectorEnv")


def env_version(env_id: str) -> int:
    """N of an id ending in ``-v<N>`` (recorded beside policies and start sets, so that a file
    made for one version of an env is not read as another's); ValueError without one."""
    tail = env_id.rsplit("-v", 1)
    if len(tail) != 2 or not tail[1].isdigit():
        raise ValueError(f"env id {env_id!r} has no -v<N> version suffix")
    return int(tail[1])


def make_vec(num_envs: int, env_id: str = "AsvDocking-v0", **kwargs):
    """The batched env (many hulls in one MuJoCo model) for a registered id."""
    from .batched import AsvDockingVectorEnv

    if env_id not in VARIANTS:
        raise ValueError(f"unknown env id {env_id!r}; known: {sorted(VARIANTS)}")
    return AsvDockingVectorEnv(num_envs, **{**VARIANTS[env_id], **kwargs})


def make_mixed_vec(num_envs: int, env_ids, **kwargs):
    """The batched env with its models split evenly across registered ids (domain
    randomisation): model k has ``env_ids[k % len(env_ids)]``'s settings, with ``kwargs``
    on top. ``num_envs`` must fill whole models for every id (``hulls_per_model``, 16)."""
    from .batched import AsvDockingVectorEnv

    ids = list(env_ids)
    unknown = [i for i in ids if i not in VARIANTS]
    if not ids or unknown:
        raise ValueError(f"env_ids must be a non-empty list of registered ids; unknown: {unknown}; "
                         f"known: {sorted(VARIANTS)}")
    return AsvDockingVectorEnv(num_envs, mix=[dict(VARIANTS[i]) for i in ids], **kwargs)


def level(env_id: str) -> str:
    """The level (``LEVELS`` key) of a registered id; ValueError for an unknown one."""
    for name, ids in LEVELS.items():
        if env_id in ids:
            return name
    raise ValueError(f"unknown env id {env_id!r}; known: {sorted(VARIANTS)}")


__all__ = ["HELD_OUT", "LEVELS", "VARIANTS", "env_version", "level", "make_mixed_vec", "make_vec"]
