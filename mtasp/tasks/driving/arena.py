"""Arenas: the pure geometry of the driving tasks (no PyBullet here).

Every arena is a square floor, ``[-interior, interior]^2``, closed by border walls of
``wall_thickness``; the occupancy map covers the arena and its walls. On top of that:

* :class:`BlockArena` - ``n_obstacles`` boxes of a configurable size, every one re-drawn (position
  and, by default, orientation) at each reset;
* :class:`RacetrackArena` - a closed rounded-rectangle track between an inner and an outer wall,
  built from straight box segments (arcs are polygonised), that the car has to drive around.

Arenas answer the geometric questions of a task: which boxes exist, where a goal may lie and
why not, where the car may spawn. Because they need no simulator, a task's spec, goal validity
and goal sampling are available to a learner without PyBullet.
"""

from __future__ import annotations

import abc
import functools
import math
import struct
from dataclasses import dataclass

import numpy as np

from mtasp.tasks.driving.geometry import as_boxes, boxes_overlap, points_in_boxes

SPAWN_ATTEMPTS = 2000


@dataclass(frozen=True)
class Arena(abc.ABC):
    """A square arena with border walls; subclasses add walls and movable obstacles."""

    interior: float = 11.0          # half side of the drivable square
    wall_thickness: float = 1.0
    spawn_clearance: float = 0.3    # free margin around the car's footprint at spawn
    n_obstacles: int = 0            # movable boxes, all re-drawn at every reset
    obstacle_size: tuple[float, float] = (2.0, 2.0)  # their (x, y) side lengths
    rotate_obstacles: bool = True

    def __post_init__(self) -> None:
        if not self.interior > 0 or not self.wall_thickness > 0 or self.spawn_clearance < 0:
            raise ValueError("interior and wall_thickness must be > 0 and spawn_clearance >= 0")
        if isinstance(self.n_obstacles, bool) or not isinstance(self.n_obstacles, int | np.integer) \
                or self.n_obstacles < 0:
            raise ValueError(f"n_obstacles must be a non-negative integer, got {self.n_obstacles!r}")
        size = np.asarray(self.obstacle_size, dtype=np.float64)
        if size.shape != (2,) or not np.all(size > 0):
            raise ValueError(f"obstacle_size must be two positive side lengths, got {self.obstacle_size!r}")
        if float(np.hypot(*size)) >= 2 * self.interior:
            raise ValueError(f"obstacle_size {self.obstacle_size} does not fit in the arena")
        object.__setattr__(self, "obstacle_size", (float(size[0]), float(size[1])))

    @property
    def map_half(self) -> float:
        """Half side of the square covered by the occupancy map (walls included)."""
        return self.interior + self.wall_thickness

    @functools.cached_property
    def static_boxes(self) -> np.ndarray:
        """``float64[K, 5]``: every fixed wall (border walls first)."""
        i, t = self.interior, self.wall_thickness
        half_long = i + t
        border = np.array([
            [0.0, i + t / 2, half_long, t / 2, 0.0], [0.0, -i - t / 2, half_long, t / 2, 0.0],
            [i + t / 2, 0.0, t / 2, i, 0.0], [-i - t / 2, 0.0, t / 2, i, 0.0],
        ])
        return np.concatenate([border, as_boxes(self.extra_walls())])

    def extra_walls(self) -> np.ndarray:
        """Fixed walls inside the arena (none for an open arena)."""
        return np.zeros((0, 5))

    # -- movable obstacles ---------------------------------------------------------------------
    def sample_obstacles(self, rng: np.random.Generator) -> np.ndarray:
        """``float64[n_obstacles, 3]``: (x, y, yaw) of every movable obstacle.

        Each centre is uniform over the positions that keep the box inside the arena and, when
        ``rotate_obstacles``, each yaw is uniform; boxes may overlap each other.
        """
        half_diagonal = math.hypot(*self.obstacle_half) if self.rotate_obstacles else max(self.obstacle_half)
        reach = self.interior - half_diagonal
        xy = rng.uniform(-reach, reach, size=(self.n_obstacles, 2))
        yaw = (rng.uniform(0.0, math.pi, size=(self.n_obstacles, 1)) if self.rotate_obstacles
               else np.zeros((self.n_obstacles, 1)))
        return np.concatenate([xy, yaw], axis=1)

    @property
    def obstacle_half(self) -> tuple[float, float]:
        return self.obstacle_size[0] / 2, self.obstacle_size[1] / 2

    def obstacle_boxes(self, poses: np.ndarray) -> np.ndarray:
        """Boxes of the obstacles at ``poses`` (``[n, 3]``)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        half = np.broadcast_to(np.asarray(self.obstacle_half, dtype=np.float64), (len(poses), 2))
        return np.concatenate([poses[:, :2], half, poses[:, 2:]], axis=1)

    # -- goals ---------------------------------------------------------------------------------
    def off_region(self, points: np.ndarray) -> np.ndarray:
        """``bool[...]``: points inside the square but outside the drivable region (e.g. the infield)."""
        return np.zeros(np.shape(points)[:-1], dtype=bool)

    def invalid_reason(self, point: np.ndarray, obstacles: np.ndarray) -> str:
        """Why ``point`` (x, y) is not a valid goal given the obstacle boxes; "" when it is valid."""
        point = np.asarray(point, dtype=np.float64)
        if np.any(np.abs(point) > self.interior):
            return f"outside the arena [-{self.interior:g}, {self.interior:g}]^2"
        in_wall = points_in_boxes(point, self.static_boxes)
        if in_wall.any():
            return f"inside a wall (wall {int(np.argmax(in_wall))})"
        in_obstacle = points_in_boxes(point, obstacles)
        if in_obstacle.any():
            return f"inside obstacle {int(np.argmax(in_obstacle))}"
        if self.off_region(point):
            return self.off_region_reason
        return ""

    off_region_reason = "outside the drivable region"

    def free(self, points: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """``bool[...]``: which points are valid goals (vectorised :meth:`invalid_reason`)."""
        points = np.asarray(points, dtype=np.float64)
        inside = np.all(np.abs(points) <= self.interior, axis=-1)
        blocked = points_in_boxes(points, np.concatenate([self.static_boxes, as_boxes(obstacles)]))
        return inside & ~blocked.any(-1) & ~self.off_region(points)

    def sample_free_point(self, rng: np.random.Generator, obstacles: np.ndarray) -> np.ndarray:
        """A point uniform over the free space (rejection sampling in batches)."""
        for _ in range(100):
            candidates = rng.uniform(-self.interior, self.interior, size=(64, 2))
            ok = self.free(candidates, obstacles)
            if ok.any():
                return candidates[int(np.argmax(ok))]
        raise RuntimeError("the arena has (almost) no free space to sample a goal from")

    # -- spawn ---------------------------------------------------------------------------------
    @abc.abstractmethod
    def spawn_candidate(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A candidate (x, y, yaw) for the car, checked for clearance by :meth:`sample_spawn`."""

    def sample_spawn(self, rng: np.random.Generator, obstacles: np.ndarray,
                     car_half: tuple[float, float]) -> tuple[float, float, float] | None:
        """A collision-free car pose (footprint clear of every box by ``spawn_clearance``), or None."""
        boxes = np.concatenate([self.static_boxes, as_boxes(obstacles)])
        for _ in range(SPAWN_ATTEMPTS):
            x, y, yaw = self.spawn_candidate(rng)
            footprint = np.array([x, y, car_half[0], car_half[1], yaw])
            if (self.free(np.array([x, y]), obstacles)
                    and not boxes_overlap(footprint, boxes, self.spawn_clearance).any()):
                return x, y, yaw
        return None


@dataclass(frozen=True)
class BlockArena(Arena):
    """An open square with ``n_obstacles`` boxes of ``obstacle_size``; the car spawns anywhere
    clear of them, facing any direction."""

    n_obstacles: int = 5

    def spawn_candidate(self, rng: np.random.Generator) -> tuple[float, float, float]:
        x, y = rng.uniform(-self.interior, self.interior, size=2)
        return float(x), float(y), float(rng.uniform(-math.pi, math.pi))


@dataclass(frozen=True)
class RacetrackArena(Arena):
    """A closed track: a rounded rectangle centreline with half extents ``centre_half``, corner
    radius ``corner_radius`` and ``half_width`` either side, walled on both sides.

    The infield (inside the inner wall) and the outfield (outside the outer wall) are off the
    track: goals there are invalid. The car spawns on the track, heading along it in a random
    direction (clockwise or not) give or take ``heading_noise``.
    """

    centre_half: tuple[float, float] = (8.0, 5.5)
    corner_radius: float = 3.5
    half_width: float = 2.0
    track_wall: float = 0.5
    segment_length: float = 0.75    # longest straight segment approximating an arc
    heading_noise: float = 0.3

    def __post_init__(self) -> None:
        super().__post_init__()
        a, b = self.centre_half
        if not 0 < self.half_width < self.corner_radius <= min(a, b):
            raise ValueError("need 0 < half_width < corner_radius <= min(centre_half)")
        if max(a, b) + self.half_width + self.track_wall > self.interior:
            raise ValueError("the outer wall of the track does not fit inside the arena")

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance from the centreline's rounded rectangle (negative inside it)."""
        points = np.asarray(points, dtype=np.float64)
        q = np.abs(points) - (np.asarray(self.centre_half) - self.corner_radius)
        outside = np.hypot(np.maximum(q[..., 0], 0), np.maximum(q[..., 1], 0))
        return outside + np.minimum(np.maximum(q[..., 0], q[..., 1]), 0) - self.corner_radius

    def off_region(self, points: np.ndarray) -> np.ndarray:
        return np.abs(self.signed_distance(points)) > self.half_width

    off_region_reason = "off the track (infield or outfield)"

    def extra_walls(self) -> np.ndarray:
        a, b = self.centre_half
        walls = []
        for offset, grow in ((self.half_width, 1.0), (-self.half_width, -1.0)):   # outer, inner
            face = self.corner_radius + offset           # corner radius of the track-facing face
            middle = face + grow * self.track_wall / 2   # radius of the wall's centreline
            sx, sy = a - self.corner_radius, b - self.corner_radius  # half lengths of the straights
            ry, rx = b + offset + grow * self.track_wall / 2, a + offset + grow * self.track_wall / 2
            walls += [[0, ry, sx, self.track_wall / 2, 0], [0, -ry, sx, self.track_wall / 2, 0],
                      [rx, 0, self.track_wall / 2, sy, 0], [-rx, 0, self.track_wall / 2, sy, 0]]
            # The outer wall's faces must meet on its far side, the inner wall's on its track side.
            far = face + self.track_wall if grow > 0 else face
            count = max(2, math.ceil(face * math.pi / 2 / self.segment_length))
            step = math.pi / 2 / count
            for qx, qy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                base = math.atan2(qy, qx) - math.pi / 4
                for k in range(count):
                    angle = base + (k + 0.5) * step
                    half_length = far * math.tan(step / 2) + 1e-3
                    walls.append([qx * sx + middle * math.cos(angle), qy * sy + middle * math.sin(angle),
                                  self.track_wall / 2, half_length, angle])
        return np.array(walls, dtype=np.float64)

    def heading(self, point: np.ndarray) -> float:
        """Counter-clockwise direction of travel along the track at ``point``."""
        sx, sy = np.asarray(self.centre_half) - self.corner_radius
        qx, qy = abs(point[0]) - sx, abs(point[1]) - sy
        if qx > 0 and qy > 0:
            nx, ny = math.copysign(qx, point[0]), math.copysign(qy, point[1])
        elif qx > qy:
            nx, ny = math.copysign(1.0, point[0]), 0.0
        else:
            nx, ny = 0.0, math.copysign(1.0, point[1])
        return math.atan2(nx, -ny)  # the outward normal turned by +90 degrees

    def spawn_candidate(self, rng: np.random.Generator) -> tuple[float, float, float]:
        while True:
            point = rng.uniform(-self.interior, self.interior, size=2)
            if not self.off_region(point):
                break
        yaw = self.heading(point) + (math.pi if rng.random() < 0.5 else 0.0)
        yaw += rng.uniform(-self.heading_noise, self.heading_noise)
        return float(point[0]), float(point[1]), float(math.remainder(yaw, 2 * math.pi))


_LAYOUT_MAGIC = b"MTDL"
_LAYOUT_VERSION = 1
_HEADER = struct.Struct("<4sHH")  # magic, version, number of obstacles


@dataclass(frozen=True)
class Layout:
    """One start state's geometry: the obstacles' poses and the car's pose (the car is at rest).

    Its bytes (:meth:`to_bytes`) are a :class:`~mtasp.tasks.base.StartState`'s ``data``: a small
    header and float64 values, so a layout crosses processes without losing a bit.
    """

    obstacles: np.ndarray                 # float64[n, 3]: x, y, yaw
    car: tuple[float, float, float]       # x, y, yaw

    def to_bytes(self) -> bytes:
        obstacles = np.ascontiguousarray(self.obstacles, dtype="<f8").reshape(-1, 3)
        return (_HEADER.pack(_LAYOUT_MAGIC, _LAYOUT_VERSION, len(obstacles)) + obstacles.tobytes()
                + np.asarray(self.car, dtype="<f8").tobytes())

    @classmethod
    def from_bytes(cls, data: bytes) -> Layout:
        """Parse :meth:`to_bytes`; raise ``ValueError`` naming what is wrong with malformed data."""
        if len(data) < _HEADER.size:
            raise ValueError(f"start state data too short ({len(data)} bytes) to be a driving layout")
        magic, version, count = _HEADER.unpack_from(data)
        if magic != _LAYOUT_MAGIC or version != _LAYOUT_VERSION:
            raise ValueError(f"start state data is not a driving layout (magic {magic!r}, version {version})")
        expected = _HEADER.size + 8 * (3 * count + 3)
        if len(data) != expected:
            raise ValueError(f"driving layout with {count} obstacles needs {expected} bytes, got {len(data)}")
        values = np.frombuffer(data, dtype="<f8", offset=_HEADER.size).astype(np.float64)
        if not np.all(np.isfinite(values)):
            raise ValueError("driving layout contains NaN or inf")
        car = values[-3:]
        return cls(obstacles=values[:-3].reshape(count, 3), car=(float(car[0]), float(car[1]), float(car[2])))
