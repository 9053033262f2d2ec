"""highway-env backend: the stand-in for the ResAct paper's CARLA highway task (DBC's Town04 setting).

The paper (after DBC, Zhang et al. 2021) drives a car along CARLA Town04's highway for 1000 simulator ticks among
other traffic, rewarded per tick by ``v . u_highway * dt - 1e-4 * impulse - 1.0 * |steer|``, and reports five driving
metrics (Table 4). This backend builds the same task from highway-env's straight multi-lane highway with IDM traffic:

- Tick: one simulator step of ``1 / ticks_per_second`` s; highway-env's ``simulation_frequency`` and
  ``policy_frequency`` are both ``ticks_per_second`` (20: CARLA's 20 FPS in DBC), so each ``step()`` is one tick and
  ``episode_env_steps`` (1000) counts ticks: 50 s of driving, as in DBC. Action repeat works on ticks (DBC: 4).
- Actions in CARLA's order ``[steer, throttle_brake]`` in [-1, 1] (``CarlaActionOrder`` swaps them into highway-env's
  ``[acceleration, steering]``): steer +1 is full right (``max_steering_rad`` of front-wheel angle), throttle_brake
  +1 is ``max_acceleration_mps2`` of acceleration and -1 the same deceleration (the brake pedal). Braking stops the
  car; it never reverses (CARLA's ``reverse=False``).
- Reward per tick: ``progress_m - collision_weight * impulse_ns - steer_weight * |steer|`` (DBC's constants 1e-4
  and 1.0). ``progress_m`` is the car's displacement during the tick projected on the road direction (= v . u * dt of
  the simulator's Euler step).
- Collisions: highway-env reports a crash but no impulse, so the impulse is a proxy: a perfectly inelastic impact of
  two cars of ``vehicle_mass_kg`` each, ``J = (m / 2) * |v_ego - v_other|`` at the tick of contact (reduced mass
  times relative speed), summed over the cars hit; leaving the road counts as hitting the guard rail at its edge,
  ``J = m * |v_ego . n|`` (n: the road's normal). Either ends the episode (``terminated``): highway-env stops a
  crashed car, so nothing is left to learn after it. With m = 1500 kg a 5 m/s rear-end gives 3750 N*s, the order of
  CARLA's impulses in Table 4.
- Pixels: highway-env's top-down view following the car, ``image_size`` square (at most ``MAX_IMAGE_SIZE``, 1024),
  ``view_length_m`` of road across, rendered offscreen by pygame (no display needed).
- Metrics: ``resact_bench.envs.backends.metrics.DrivingMetrics`` (episode reward, distance, crash intensity, average
  steer, average brake), from the per-tick record ``info["driving"]``.

Table kwargs (all optional; defaults in ``DEFAULTS``): see ``envs/highway.toml``.
"""

from __future__ import annotations

import os

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    # pygame needs a video driver even offscreen; 'offscreen' draws headless without probing X11/Wayland.
    # ('dummy' also works here: highway-env turns drawing off under it, CarlaHighwayEnv turns it back on.)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402
from highway_env.envs.common.action import action_factory  # noqa: E402
from highway_env.envs.common.graphics import EnvViewer  # noqa: E402
from highway_env.envs.common.observation import ObservationType  # noqa: E402
from highway_env.envs.highway_env import HighwayEnvFast  # noqa: E402
from highway_env.vehicle.graphics import VehicleGraphics  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from resact_bench.envs.backends import check_image_size  # noqa: E402
from resact_bench.envs.backends.metrics import DrivingMetrics  # noqa: E402
from resact_bench.errors import InvalidOverrideError  # noqa: E402

EPISODE_METRICS = DrivingMetrics  # placed above the time limit by resact_bench.make

__all__ = ["DEFAULTS", "CAMERAS", "MAX_IMAGE_SIZE", "CarlaHighwayEnv", "CarlaActionOrder", "make_env"]

DEFAULTS: dict[str, Any] = {
    "ticks_per_second": 20,  # simulator ticks per second (DBC's CARLA runs at 20 FPS)
    "lanes_count": 4,  # lanes of the highway (Town04's highway has 4 per direction)
    "vehicles_count": 20,  # IDM cars spawned ahead of the ego car (DBC: 20 autopilot cars)
    "vehicles_density": 1.0,  # highway-env's spacing factor of the traffic (higher: denser)
    "initial_speed_mps": 25.0,  # ego speed at reset, m/s (highway-env's; the traffic drives at 21-24 m/s)
    "max_steering_rad": 0.1,  # front-wheel angle at |steer| = 1, rad (highway-env's default pi/4 spins a car at 25 m/s)
    "max_acceleration_mps2": 5.0,  # acceleration at throttle_brake = +1 and deceleration at -1, m/s^2
    "view_length_m": 48.0,  # metres of road across the frame (84 px: 1.75 px/m, a car is 9 x 3.5 px)
    "collision_weight": 1e-4,  # reward per N*s of collision impulse (DBC's lambda_i)
    "steer_weight": 1.0,  # reward per unit of |steer| per tick (DBC's lambda_s)
    "vehicle_mass_kg": 1500.0,  # mass of every car, for the impulse proxy
}

MAX_IMAGE_SIZE = 1024
"""Largest ``image_size``: pygame draws every frame on the CPU (``benchmarks/README.md``, "Figures behind the code's
choices", has the costs), and the view spans ``view_length_m`` of road whatever the size, so larger frames only cost
time."""

CAMERAS = (0, "top_down")
"""The one camera: highway-env's top-down view centred on the ego car (id 0)."""


class _EgoState(ObservationType):
    """A cheap state observation (x, y, heading, speed): ``PixelObservation`` replaces it, and highway-env's
    default ``Kinematics`` observation (pandas) costs more than the physics."""

    def space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (4,), np.float32)

    def observe(self) -> np.ndarray:
        v = self.observer_vehicle
        return np.array([v.position[0], v.position[1], v.heading, v.speed], np.float32)


class _NoReverseVehicle(Vehicle):
    """highway-env's kinematic bicycle, except that braking can at most stop the car (CARLA's ``reverse=False``)."""

    def step(self, dt: float) -> None:
        self.clip_actions()
        self.action["acceleration"] = max(self.action["acceleration"], -max(self.speed, 0.0) / dt)
        super().step(dt)


class CarlaHighwayEnv(HighwayEnvFast):
    """highway-env's fast highway with DBC's CARLA reward, termination at a crash or off-road, and per-tick records.

    Actions are highway-env's ``[acceleration, steering]`` in [-1, 1] (wrap with ``CarlaActionOrder`` for CARLA's
    order). ``info["driving"]`` of every step holds the tick's ``progress_m``, ``impulse_ns``, ``steer``,
    ``throttle``, ``crashed``, ``off_road``; ``info["rewards"]`` the three reward terms. Episodes never truncate
    here: wrap with a ``TimeLimit`` of ``episode_env_steps`` ticks.
    """

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "carla_task": {
                    k: DEFAULTS[k] for k in ("collision_weight", "steer_weight", "vehicle_mass_kg", "initial_speed_mps")
                }
            }
        )
        return config

    def define_spaces(self) -> None:
        self.observation_type = _EgoState(self)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _create_vehicles(self) -> None:
        super()._create_vehicles()
        # the ego car brakes to a stop and never reverses; its initial speed comes from the table
        old = self.vehicle
        ego = _NoReverseVehicle(self.road, old.position, old.heading, self.config["carla_task"]["initial_speed_mps"])
        ego.color = VehicleGraphics.EGO_COLOR
        self.road.vehicles[self.road.vehicles.index(old)] = ego
        self.controlled_vehicles = [ego]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        info.pop("action", None)  # highway-env puts a random action (unseeded) in the reset info
        return obs, info

    def _reset(self) -> None:
        super()._reset()
        self._tick = {
            "progress_m": 0.0,
            "impulse_ns": 0.0,
            "steer": 0.0,
            "throttle": 0.0,
            "crashed": False,
            "off_road": False,
        }

    def _simulate(self, action=None) -> None:
        ego = self.vehicle
        lane = self.road.network.get_lane(ego.lane_index)
        heading = lane.heading_at(lane.local_coordinates(ego.position)[0])
        along = np.array([np.cos(heading), np.sin(heading)])  # u_highway
        start = ego.position.copy()
        super()._simulate(action)

        mass = self.config["carla_task"]["vehicle_mass_kg"]
        impulse = 0.0
        crashed, off_road = bool(ego.crashed), not ego.on_road
        if crashed:
            # the cars in contact (highway-env marks both cars of a collision crashed): reduced mass m/2 times the
            # relative speed each; a crash with no car in contact (a road object) counts as hitting a wall
            hit = [
                v
                for v in self.road.vehicles
                if v is not ego
                and v.crashed
                and np.linalg.norm(v.position - ego.position) <= (v.diagonal + ego.diagonal) / 2
            ]
            impulse = (
                sum(mass / 2 * float(np.linalg.norm(ego.velocity - v.velocity)) for v in hit)
                if hit
                else mass * float(np.linalg.norm(ego.velocity))
            )
        elif off_road:
            normal = np.array([-along[1], along[0]])
            impulse = mass * abs(float(ego.velocity @ normal))
        clipped = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) if action is not None else np.zeros(2)
        self._tick = {
            "progress_m": float((ego.position - start) @ along),
            "impulse_ns": float(impulse),
            "steer": float(clipped[1]),
            "throttle": float(clipped[0]),
            "crashed": crashed,
            "off_road": off_road,
        }

    def _rewards(self, action) -> dict[str, float]:
        weights = self.config["carla_task"]
        return {
            "progress": self._tick["progress_m"],
            "collision": -weights["collision_weight"] * self._tick["impulse_ns"],
            "steer": -weights["steer_weight"] * abs(self._tick["steer"]),
        }

    def _reward(self, action) -> float:
        return float(sum(self._rewards(action).values()))

    def _is_terminated(self) -> bool:
        return bool(self._tick["crashed"] or self._tick["off_road"])

    def _is_truncated(self) -> bool:
        return False

    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        info["driving"] = dict(self._tick)
        return info

    def render(self):
        if self.render_mode == "rgb_array" and self.viewer is None:
            self.viewer = EnvViewer(self)
            self.viewer.enabled = True  # highway-env disables drawing under SDL_VIDEODRIVER=dummy: black frames
        return super().render()


class CarlaActionOrder(gym.ActionWrapper):
    """Take CARLA's ``[steer, throttle_brake]`` and pass highway-env's ``[acceleration, steering]``.

    Both are in [-1, 1]; only the order changes (the scale lives in the table: ``max_steering_rad``,
    ``max_acceleration_mps2``).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.action_space
        if not (isinstance(space, spaces.Box) and space.shape == (2,)):
            raise TypeError(f"CarlaActionOrder needs a Box action space of shape (2,), got {space!r}")
        self.action_space = spaces.Box(space.low[::-1].copy(), space.high[::-1].copy(), (2,), space.dtype)

    def action(self, action):
        action = np.asarray(action)
        return np.array([action[1], action[0]], dtype=self.env.action_space.dtype)


_MIN_INT = {"ticks_per_second": 1, "lanes_count": 1, "vehicles_count": 0}  # kwargs that are counts, and their minimum
_NON_NEGATIVE = ("initial_speed_mps", "collision_weight", "steer_weight")  # may be 0; every other number must be > 0


def _kwargs(spec) -> dict[str, Any]:
    """The table kwargs over ``DEFAULTS``, checked: unknown keys and bad values say what is allowed."""
    unknown = set(spec.kwargs) - set(DEFAULTS)
    if unknown:
        allowed = ", ".join(f"{k} (default {v})" for k, v in DEFAULTS.items())
        raise InvalidOverrideError(f"task {spec.name}: unknown highway kwargs {sorted(unknown)}; allowed: {allowed}")
    kwargs = {**DEFAULTS, **spec.kwargs}
    for key, value in kwargs.items():
        is_int = isinstance(value, int) and not isinstance(value, bool)
        if key in _MIN_INT:
            ok, wanted = is_int and value >= _MIN_INT[key], f"an int >= {_MIN_INT[key]}"
        elif key in _NON_NEGATIVE:
            ok, wanted = (is_int or isinstance(value, float)) and value >= 0, "a number >= 0"
        else:
            ok, wanted = (is_int or isinstance(value, float)) and value > 0, "a number > 0"
        if not ok:
            raise InvalidOverrideError(f"task {spec.name}: highway kwarg {key} must be {wanted}, got {value!r}")
    return kwargs


def make_env(spec) -> gym.Env:
    """The CARLA-like highway task of ``spec``: CARLA action order, driving metrics, ``image_size`` frames."""
    if spec.camera not in CAMERAS:
        raise InvalidOverrideError(
            f"task {spec.name}: highway has one camera, the top-down view: camera must be 0 or 'top_down', "
            f"got {spec.camera!r}"
        )
    kw = _kwargs(spec)
    check_image_size(spec, MAX_IMAGE_SIZE, "pygame draws each frame on the CPU; larger ones only cost time")
    size = spec.image_size
    config = {
        "action": {
            "type": "ContinuousAction",
            "acceleration_range": [-kw["max_acceleration_mps2"], kw["max_acceleration_mps2"]],
            "steering_range": [-kw["max_steering_rad"], kw["max_steering_rad"]],
        },
        # one simulator step per env step: a tick
        "simulation_frequency": kw["ticks_per_second"],
        "policy_frequency": kw["ticks_per_second"],
        "lanes_count": kw["lanes_count"],
        "vehicles_count": kw["vehicles_count"],
        "vehicles_density": float(kw["vehicles_density"]),
        "screen_width": size,
        "screen_height": size,
        "scaling": size / float(kw["view_length_m"]),
        "carla_task": {
            k: float(kw[k]) for k in ("collision_weight", "steer_weight", "vehicle_mass_kg", "initial_speed_mps")
        },
    }
    env = CarlaHighwayEnv(config=config, render_mode="rgb_array")
    env = CarlaActionOrder(env)
    return env
