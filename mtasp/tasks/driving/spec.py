"""The static description of the driving tasks: settings, observation layout and TaskSpec.

Pure geometry, no PyBullet: a learner builds its networks from :func:`driving_spec`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtasp.tasks.base import ArraySpec, MapGrid, TaskSpec
from mtasp.tasks.driving.arena import Arena
from mtasp.tasks.driving.car import CarParams

OBSERVATION_LAYOUT = ("x", "y", "sin_yaw", "cos_yaw", "forward_speed", "lateral_speed", "yaw_rate",
                      "steering")
MAP_CHANNELS = ("car", "obstacles", "goal")


# equal to the Literal of SimulationConfig.static_bodies (a test checks it): the task layer
# does not import the config
STATIC_BODIES = ("multibody", "rigid")


@dataclass(frozen=True)
class DrivingConfig:
    """Simulation and task settings shared by every driving task."""

    control_dt: float = 1 / 30
    substeps: int = 1
    solver_iterations: int = 10
    success_radius: float = 1.0
    map_size: int = 75
    coverage_bins: int = 50
    state_cache: int = 256      # parsed layouts and their map channels kept per task (LRU)
    maps: bool = True
    """Draw the occupancy map into every observation. False: vector observations only, and a spec
    without the map, for learners that never read it (``network.map_encoder: none``); the task
    still knows its grid (``DrivingTask.map_grid``) for the oracle, renders and videos."""
    static_bodies: str = "multibody"
    """How PyBullet holds the ground, the walls and the obstacles (bodies that never move during a
    step): ``multibody`` (each a massless ``btMultiBody``: the default, and what every driving cell committed
    before this option ran) or
    ``rigid`` (static rigid bodies, ``useMaximalCoordinates``): a racetrack step about 30% cheaper,
    since the solver skips them, but wall contacts differ in the last bits, so runs made with one
    do not replay with the other."""

    def __post_init__(self) -> None:
        if not self.control_dt > 0 or self.substeps < 1 or self.solver_iterations < 1:
            raise ValueError("control_dt must be > 0, substeps and solver_iterations >= 1")
        if not self.success_radius > 0 or self.map_size < 8 or self.state_cache < 1:
            raise ValueError("success_radius must be > 0, map_size >= 8 and state_cache >= 1")
        if self.static_bodies not in STATIC_BODIES:
            raise ValueError(f"static_bodies must be one of {', '.join(STATIC_BODIES)}, "
                             f"got {self.static_bodies!r}")


def driving_spec(name: str, arena: Arena, config: DrivingConfig | None = None,
                 car: CarParams | None = None) -> TaskSpec:
    """The static spec of a driving task (pure geometry: no simulator is built)."""
    config, car = config or DrivingConfig(), car or CarParams()
    half = arena.map_half
    high = [half, half, 1, 1, *_dynamic_bounds(car)]
    observation = ArraySpec((8,), np.float32, low=[-v for v in high], high=high)
    goal = ArraySpec((2,), np.float32, low=-arena.interior, high=arena.interior)
    action = ArraySpec((2,), np.float32, low=[0.0, -car.max_steer], high=[1.0, car.max_steer])
    if not config.maps:
        return TaskSpec(name=name, observation=observation, goal=goal, action=action, success_reward=5.0)
    grid = driving_map_grid(arena, config)
    occupancy = ArraySpec((len(MAP_CHANNELS), *grid.size), np.uint8, low=0, high=1)
    return TaskSpec(name=name, observation=observation, goal=goal, action=action,
                    occupancy_map=occupancy, map_grid=grid, success_reward=5.0)


def driving_map_grid(arena: Arena, config: DrivingConfig) -> MapGrid:
    """The occupancy map's geometry: ``map_size`` square cells over the arena, goal disks of
    ``success_radius``."""
    half, size = arena.map_half, config.map_size
    return MapGrid(low=(-half, -half), high=(half, half), size=(size, size),
                   goal_radius=config.success_radius)


def _dynamic_bounds(car: CarParams) -> tuple[float, float, float, float]:
    """Bounds of forward speed, lateral speed, yaw rate and steering angle in the observation.

    Generous (2.5x top speed, 20 rad/s, 1 rad); the observation is clipped to them so it always
    lies in its space, which only a physics blow-up could make matter.
    """
    speed = 2.5 * car.max_speed
    return speed, speed, 20.0, 1.0
