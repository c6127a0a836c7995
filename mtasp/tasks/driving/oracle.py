"""A reachability oracle for the driving tasks: a scripted planner and controller.

It measures the ceiling of the task (the "physical limit" row of every driving table): how
many goals a competent driver reaches within a horizon, acting through the task's ordinary
``step`` interface. It is privileged only in what it plans from, the layout's geometry:

* **plan** (once per start state and goal): A* (``networkx.astar_path``) over the occupancy
  map's grid (``task.map_grid``, 75 x 75 cells of 0.32 m). A cell is free when its centre is
  at least ``clearance`` from every wall and obstacle (the car's half width plus a margin) and
  on the drivable region; steps near walls cost more (``wall_penalty``), so the path keeps to
  the middle of gaps where it can. A goal inside the no-go margin is approached through the
  nearest free cell (success counts within 1 m, so that still reaches it);
* **drive** (every step, from the observation vector only): pure pursuit towards a point
  ``lookahead`` ahead on the path, steering with the bicycle model's law
  ``atan(2 L sin(alpha) / lookahead)``; the throttle tracks a target speed limited by the
  path's curvature ahead (the car slides above about 4 m/s^2 of lateral acceleration) and
  slowed while the path lies behind the car (it has no reverse, so it turns on the spot's
  tightest radius, about 1 m).

:class:`OracleDriver` has the :class:`~mtasp.learning.policy.Policy` call shape
(``act(observation, sigma, rng)``, ``version``), so it plays evaluation turns through the
same :class:`~mtasp.trial.turn.TurnMachine` as a trained student (:func:`success_rate`).
:class:`~mtasp.learning.policy.RandomPolicy` is the other bound: uniform random actions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import networkx as nx
import numpy as np

from mtasp.seeding import generator
from mtasp.tasks.base import GoalTask, TaskObservation
from mtasp.tasks.driving.geometry import distance_to_boxes
from mtasp.tasks.driving.task import DrivingTask

if TYPE_CHECKING:  # the turn machine is imported where it runs (it pulls in the learning package)
    from mtasp.learning.policy import Actor

TURN_ROOM = 0.7       # m of clearance along the turning circle the chassis needs (its half diagonal + margin)
TURN_PENALTY_S = 2.5  # s a turn round at full lock costs against driving on
CRUISE_SPEED = 2.8    # m/s: a path's length over this is its time in the planner's comparison
NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class OracleSettings:
    """The planner's and the controller's constants (chosen once on fixed seeds, see docs/driving.md)."""

    clearance: float = 0.45         # m from a cell centre to any wall: half the car's width + 0.2 m
    comfort: float = 1.2            # m: cells closer than this to a wall cost more ...
    wall_penalty: float = 4.0       # ... up to this factor on a step's length
    lookahead: float = 1.2          # m ahead on the path at rest; grows with speed
    lookahead_per_speed: float = 0.25
    max_speed: float = 3.6          # m/s (top speed is 4)
    lateral_accel: float = 2.5      # m/s^2 allowed in the curves ahead
    turn_speed: float = 1.2         # m/s while the path lies behind the car
    speed_gain: float = 0.3         # throttle per m/s of speed error, on top of the feed-forward
    smoothing: float = 0.75         # m: moving-average half width, rounds the grid's 45-degree turns


class PathPlanner:
    """Grid A* over a driving task's map grid, from the current layout's geometry."""

    def __init__(self, task: DrivingTask, settings: OracleSettings) -> None:
        self.task, self.settings = task, settings
        grid = task.map_grid
        x, y = grid.cell_centres()
        self.centres = np.stack([x, y], axis=-1)
        self.cell = (grid.high[0] - grid.low[0]) / grid.size[1]
        self._graph_key: bytes | None = None
        self._graph: nx.Graph | None = None

    def clearance(self) -> np.ndarray:
        """``float64[rows, cols]``: each cell centre's distance to the nearest wall (0 off the track)."""
        distance = self.clearance_at(self.centres)
        inside = np.all(np.abs(self.centres) <= self.task.arena.interior, axis=-1)
        return np.where(inside & ~self.task.arena.off_region(self.centres), distance, 0.0)

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point ``[..., 2]`` to the nearest wall or obstacle (exact geometry)."""
        boxes = np.concatenate([self.task.arena.static_boxes, self.task.obstacle_boxes()])
        return distance_to_boxes(points, boxes).min(axis=-1)

    def graph(self) -> nx.Graph:
        """The free cells, 8-connected, edges weighted by length and wall proximity (cached per layout)."""
        key = self.task.obstacle_boxes().tobytes()
        if self._graph is None or key != self._graph_key:
            self._graph, self._graph_key = self._build_graph(self.clearance()), key
        return self._graph

    def _build_graph(self, clearance: np.ndarray) -> nx.Graph:
        s = self.settings
        free = clearance >= s.clearance
        penalty = 1.0 + (s.wall_penalty - 1.0) * np.clip((s.comfort - clearance) / s.comfort, 0.0, 1.0)
        graph: nx.Graph = nx.Graph()
        rows, cols = free.shape
        for r, c in zip(*np.nonzero(free), strict=True):
            for dr, dc in NEIGHBOURS[4:]:  # each undirected edge once
                rr, cc = r + dr, c + dc
                if 0 <= rr < rows and 0 <= cc < cols and free[rr, cc]:
                    weight = math.hypot(dr, dc) * self.cell * (penalty[r, c] + penalty[rr, cc]) / 2
                    graph.add_edge((int(r), int(c)), (int(rr), int(cc)), weight=weight)
        return graph

    def nearest_node(self, point: np.ndarray) -> tuple[int, int] | None:
        """The free cell nearest to ``point`` (``None`` when the map has none)."""
        nodes = np.array(list(self.graph().nodes))
        if len(nodes) == 0:
            return None
        distance = np.linalg.norm(self.centres[nodes[:, 0], nodes[:, 1]] - point, axis=-1)
        row, col = nodes[int(np.argmin(distance))]
        return int(row), int(col)

    def plan(self, start: np.ndarray, goal: np.ndarray, barrier: tuple[np.ndarray, np.ndarray] | None = None,
             ) -> np.ndarray | None:
        """``float64[K, 2]`` waypoints from ``start`` to ``goal`` (the goal last), or ``None`` if unreachable.

        ``barrier`` = (point, heading): cells in a 1.5 m deep, 8 m wide strip behind ``point``
        are closed, so the path has to leave forwards (the car's way out when it cannot turn round).
        """
        graph, begin, end = self.graph(), self.nearest_node(start), self.nearest_node(goal)
        if barrier is not None:
            point, heading = barrier
            offset = self.centres - point
            along = offset @ heading
            across = np.abs(offset @ np.array([-heading[1], heading[0]]))
            closed = (along > -1.5) & (along < 0.0) & (across < 4.0)
            graph = nx.subgraph_view(graph, filter_node=lambda node: not closed[node])
            begin = begin if begin is not None and not closed[begin] else None
        if begin is None or end is None or end not in graph or not nx.has_path(graph, begin, end):
            return None
        centres = self.centres

        def heuristic(a: tuple[int, int], b: tuple[int, int]) -> float:
            return float(np.hypot(*(centres[a] - centres[b])))

        cells = nx.astar_path(graph, begin, end, heuristic=heuristic, weight="weight")
        path = np.concatenate([np.asarray(start, np.float64)[None], centres[tuple(np.array(cells).T)],
                               np.asarray(goal, np.float64)[None]])
        return smooth(path, self.settings.smoothing)


Clearance = Callable[[np.ndarray], np.ndarray]  # points [..., 2] -> distance to the nearest wall


def turning_room(clearance_at: Clearance, position: np.ndarray, yaw: float, alpha: float, wheelbase: float,
                 max_steer: float) -> dict[int, float]:
    """For each side (+1 left, -1 right), the least distance to a wall along the full-lock
    turning circle, swept until the car faces a target at bearing ``alpha``."""
    radius = 1.1 * wheelbase / math.tan(max_steer)
    preferred = 1 if alpha >= 0 else -1
    room = {}
    for side in (1, -1):
        centre = position + side * radius * np.array([-math.sin(yaw), math.cos(yaw)])
        sweep = abs(alpha) if side == preferred else 2 * math.pi - abs(alpha)
        angles = yaw - side * math.pi / 2 + side * np.linspace(0.0, sweep, 24)
        arc = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        room[side] = float(clearance_at(arc).min())
    return room


def smooth(path: np.ndarray, half_width: float, spacing: float = 0.25) -> np.ndarray:
    """``path`` resampled every ``spacing`` m and averaged over +/- ``half_width`` m (ends kept)."""
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] < 2 * spacing:
        return path
    s = np.linspace(0.0, arc[-1], int(arc[-1] / spacing) + 1)
    points = np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=1)
    k = int(half_width / spacing)
    if k < 1:
        return points
    padded = np.concatenate([np.repeat(points[:1], k, 0), points, np.repeat(points[-1:], k, 0)])
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    averaged = np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], axis=1)
    averaged[0], averaged[-1] = points[0], points[-1]
    return averaged


class PurePursuit:
    """Follows a waypoint path with pure-pursuit steering and a curvature-limited speed."""

    def __init__(self, path: np.ndarray, settings: OracleSettings, wheelbase: float, max_steer: float,
                 top_speed: float) -> None:
        self.path, self.settings = path, settings
        self.wheelbase, self.max_steer, self.top_speed = wheelbase, max_steer, top_speed
        steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(steps)])
        self._progress = 0.0
        self._turn = 0                  # +1 / -1 while turning round at full lock
        # points [..., 2] -> distance to the nearest wall (set by the driver; None: no turn choice)
        self.clearance_at: Clearance | None = None

    @property
    def progress(self) -> float:
        """Arc length (m) of the path already driven."""
        return self._progress

    @property
    def turning(self) -> bool:
        return self._turn != 0

    def point_at(self, s: float) -> np.ndarray:
        s = float(np.clip(s, 0.0, self.arc[-1]))
        return np.array([np.interp(s, self.arc, self.path[:, 0]), np.interp(s, self.arc, self.path[:, 1])])

    def _advance(self, position: np.ndarray) -> float:
        """Arc length of the path point nearest the car, never going back along the path."""
        window = (self.arc >= self._progress - 0.5) & (self.arc <= self._progress + 3.0)
        index = np.flatnonzero(window)
        nearest = index[int(np.argmin(np.linalg.norm(self.path[index] - position, axis=1)))]
        self._progress = max(self._progress, float(self.arc[nearest]))
        return self._progress

    def curvature_ahead(self, s: float, distance: float) -> float:
        """The largest heading change per metre (over 1 m chords) in the next ``distance`` metres."""
        samples = np.array([self.point_at(s + d) for d in np.arange(0.0, distance + 1.0, 1.0)])
        chords = np.diff(samples, axis=0)
        chords = chords[np.linalg.norm(chords, axis=1) > 1e-6]
        if len(chords) < 2:
            return 0.0
        headings = np.unwrap(np.arctan2(chords[:, 1], chords[:, 0]))
        return float(np.max(np.abs(np.diff(headings))))

    def turn_side(self, position: np.ndarray, yaw: float, alpha: float) -> int:
        """+1 (left) or -1 (right): ``alpha``'s side unless the other has more room to turn round."""
        preferred = 1 if alpha >= 0 else -1
        if self.clearance_at is None:
            return preferred
        room = turning_room(self.clearance_at, position, yaw, alpha, self.wheelbase, self.max_steer)
        return preferred if room[preferred] >= min(TURN_ROOM, room[-preferred]) else -preferred

    def action(self, vector: np.ndarray) -> np.ndarray:
        s_cfg = self.settings
        position, speed = vector[:2].astype(np.float64), float(vector[4])
        yaw = math.atan2(float(vector[2]), float(vector[3]))
        s = self._advance(position)
        lookahead = s_cfg.lookahead + s_cfg.lookahead_per_speed * max(speed, 0.0)
        target = self.point_at(s + lookahead)
        dx, dy = target - position
        alpha = math.remainder(math.atan2(dy, dx) - yaw, 2 * math.pi)
        distance = max(math.hypot(dx, dy), 1e-6)
        if abs(alpha) > math.pi / 2 or (self._turn and abs(alpha) > math.pi / 4):
            # The path lies behind and there is no reverse gear: turn round at full lock, on
            # the side with room for the turning circle, and keep that side until it faces the path.
            if self._turn == 0:
                self._turn = self.turn_side(position, yaw, alpha)
            steering = self._turn * self.max_steer
        else:
            self._turn = 0
            steering = math.atan2(2 * self.wheelbase * math.sin(alpha), distance)
        kappa = self.curvature_ahead(s, 1.0 + speed)
        speed_limit = min(s_cfg.max_speed, math.sqrt(s_cfg.lateral_accel / max(kappa, 1e-3)))
        if abs(alpha) > math.pi / 2:
            speed_limit = min(speed_limit, s_cfg.turn_speed)
        throttle = speed_limit / self.top_speed + s_cfg.speed_gain * (speed_limit - speed)
        return np.array([np.clip(throttle, 0.0, 1.0), np.clip(steering, -self.max_steer, self.max_steer)],
                        dtype=np.float32)


class OracleDriver:
    """Plans when the goal or the layout changes, then drives the plan (the Policy call shape)."""

    version = 0

    def __init__(self, task: GoalTask, settings: OracleSettings | None = None) -> None:
        if not isinstance(task, DrivingTask):
            raise TypeError(f"the oracle drives a DrivingTask, got {type(task).__name__}")
        self.task: DrivingTask = task
        self.settings = settings or OracleSettings()
        self.planner = PathPlanner(task, self.settings)
        self._key: bytes | None = None
        self._pursuit: PurePursuit | None = None
        self.path: np.ndarray | None = None

    def act(self, observation: TaskObservation, explore_sigma: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        if observation.desired_goal is None:
            raise ValueError("the oracle needs a goal (it drives the student's seat, not a teacher's)")
        key = observation.desired_goal.tobytes() + self.task.obstacle_boxes().tobytes()
        if key != self._key or self._restarted(observation):
            self._replan(observation)
            self._key = key
        if self._pursuit is None:  # unreachable on the grid: stand still
            return np.zeros(2, dtype=np.float32)
        return self._pursuit.action(observation.vector)

    def _restarted(self, observation: TaskObservation) -> bool:
        """A new turn with the same goal and layout (an evaluation replayed): the car is exactly
        at rest (only a restore gives a speed of exactly 0) after the plan was under way."""
        if self._pursuit is None or observation.vector[4] != 0.0:
            return False
        moved_on = self._pursuit.progress > 0.0 or self._pursuit.turning
        return moved_on or float(np.linalg.norm(observation.vector[:2] - self._pursuit.path[0])) > 0.5

    def _replan(self, observation: TaskObservation) -> None:
        car = self.task.car_params
        position = observation.vector[:2].astype(np.float64)
        if observation.desired_goal is None:
            raise ValueError("the oracle needs a goal")
        goal = observation.desired_goal.astype(np.float64)
        yaw = math.atan2(float(observation.vector[2]), float(observation.vector[3]))
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        direct = self.planner.plan(position, goal)
        self.path = direct
        alpha = _bearing(direct, position, yaw)
        if direct is not None and abs(alpha) > math.pi / 2:
            # The direct path starts behind the car: compare turning round (if there is room)
            # with leaving forwards and going the other way round.
            room = turning_room(self.planner.clearance_at, position, yaw, alpha, car.wheelbase, car.max_steer)
            turn_cost = TURN_PENALTY_S if max(room.values()) >= TURN_ROOM else 100.0
            ahead = position + 1.0 * heading
            onward = self.planner.plan(ahead, goal, barrier=(position, heading))
            if onward is not None:
                onward = np.concatenate([position[None], onward])
                if _length(onward) / CRUISE_SPEED < _length(direct) / CRUISE_SPEED + turn_cost:
                    self.path = onward
        self._pursuit = None if self.path is None else PurePursuit(
            self.path, self.settings, car.wheelbase, car.max_steer, car.max_speed)
        if self._pursuit is not None:
            self._pursuit.clearance_at = self.planner.clearance_at


def _length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _bearing(path: np.ndarray | None, position: np.ndarray, yaw: float, distance: float = 1.5) -> float:
    """The bearing (rad, car frame) of the path's first point ``distance`` away from the car."""
    if path is None:
        return 0.0
    far = np.flatnonzero(np.linalg.norm(path - position, axis=1) >= distance)
    dx, dy = path[far[0] if len(far) else -1] - position
    return math.remainder(math.atan2(dy, dx) - yaw, 2 * math.pi)


def success_rate(task: GoalTask, driver: Actor, seeds: np.ndarray,
                 steps: int) -> tuple[float, list[int]]:
    """The share of evaluation turns (one per seed, as the student plays them) that ``driver`` wins,
    and the steps each winning turn took (``steps + 1`` for a loss)."""
    from mtasp.trial.turn import TurnConfig, TurnMachine

    used = []
    for seed in seeds:
        turn = TurnConfig(mode="eval", seed=int(seed), teacher_steps=1, student_steps=steps)
        machine, rng = TurnMachine(task, turn), generator(int(seed), "actions")
        tick = machine.start()
        while not tick.done:
            tick = machine.step(driver.act(tick.observation, 0.0, rng))
        used.append(machine.outcome.steps["student"] if machine.outcome.success["student"] else steps + 1)
    return float(np.mean(np.asarray(used) <= steps)), used
