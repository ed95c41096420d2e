"""Procedural scenario layouts: room, obstacles, start, goal and a proven collision-free path.

A layout is pure data (no MuJoCo): the scene builder turns it into MJCF, the companion's demo
plots it from JSON, and the evaluation uses its planned path length for SPL.

Frames: world NED (north, east, down), floor at down = 0, yaw clockwise from north. An
obstacle's local frame has x along its yaw ("forward") and y to its right, like a vehicle's body.

Families, easiest first (the VLFly paper's three environments):
- ``box``: open room, a few box obstacles;
- ``furniture``: cluttered room of tables, chairs, shelves, cabinets and lamps (compound boxes);
- ``barrier``: irregular walls that block the straight line from start to goal;
- ``partition``: a room split by a straight partition wall with a doorway, or a wall jutting
  from the room's wall, across the start-goal line. Not one of the paper's environments: it
  gives training walls to go around while ``barrier`` (kinked free-standing walls) stays out
  of training entirely.

Every layout is checked on an occupancy grid inflated by the vehicle radius plus a margin; a
layout without a path (or a barrier or partition layout whose straight line is open) is
regenerated from a seed derived from (scenario, seed, attempt), so ``generate_layout`` is
deterministic.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from skimage.graph import route_through_array

#: Order matters: a family's index seeds its generator, so new families are only appended.
SCENARIOS: tuple[str, ...] = ("box", "furniture", "barrier", "partition")

#: Goal items an image-recognition model can name, and the scikit-image photo that shows each.
GOAL_ITEMS: dict[str, str] = {
    "cat": "chelsea",
    "coffee cup": "coffee",
    "astronaut": "astronaut",
    "rocket": "rocket",
    "motorcycle": "motorcycle",
}

VEHICLE_RADIUS_M = 0.2  # collision sphere in the scene is 0.15 m; plan with a bit more
PATH_MARGIN_M = 0.15
#: Centre-to-obstacle clearances the reference (expert) path tries first, widest first, before
#: the minimum VEHICLE_RADIUS_M + PATH_MARGIN_M. A pilot recording a route does not shave wall
#: corners by 0.2 m; neither should the demonstrations a camera-only planner learns from. SPL
#: still uses the true shortest path (minimum clearance).
REFERENCE_CLEARANCES_M = (0.65, 0.5)
REFERENCE_DETOUR = 1.15
GRID_RESOLUTION_M = 0.1
GOAL_PANEL_OFFSET_M = 0.8  # panel stands this far behind the goal, facing the start
PANEL_HALF_WIDTH_M = 0.6


@dataclass(frozen=True)
class Part:
    """One box of a compound obstacle, in the obstacle's local frame (x forward, y right)."""

    x_m: float
    y_m: float
    bottom_m: float
    half_x_m: float
    half_y_m: float
    height_m: float


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle. ``half_x_m``/``half_y_m`` bound its whole collision footprint.

    ``parts`` empty means one solid box of that footprint and ``height_m``; otherwise the parts
    are the geometry (a table's top and legs) and the footprint is what the planner avoids.
    """

    kind: str
    name: str
    north_m: float
    east_m: float
    half_x_m: float
    half_y_m: float
    height_m: float
    yaw_rad: float = 0.0
    parts: tuple[Part, ...] = ()

    def footprint_ned(self) -> np.ndarray:
        """Corners (4, 2) of the footprint as (north, east)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        local = np.array(
            [
                [self.half_x_m, self.half_y_m],
                [self.half_x_m, -self.half_y_m],
                [-self.half_x_m, -self.half_y_m],
                [-self.half_x_m, self.half_y_m],
            ]
        )
        north = self.north_m + c * local[:, 0] - s * local[:, 1]
        east = self.east_m + s * local[:, 0] + c * local[:, 1]
        return np.stack([north, east], axis=1)

    def contains(self, north: np.ndarray, east: np.ndarray, inflate_m: float = 0.0) -> np.ndarray:
        """Whether points lie inside the footprint grown by ``inflate_m`` (a rectangle, so
        slightly conservative at the corners)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dn, de = np.asarray(north) - self.north_m, np.asarray(east) - self.east_m
        x = c * dn + s * de
        y = -s * dn + c * de
        return (np.abs(x) <= self.half_x_m + inflate_m) & (np.abs(y) <= self.half_y_m + inflate_m)


@dataclass(frozen=True)
class GoalSpot:
    """One candidate goal of a multi-goal layout: an item's panel and the way to it."""

    item: str
    image: str
    north_m: float
    east_m: float
    panel: Obstacle
    reference_path_ned: tuple[tuple[float, float], ...] = ()
    shortest_path_m: float = 0.0


@dataclass(frozen=True)
class Layout:
    """One scenario instance. The room spans north in [-half_north, half_north], same for east."""

    scenario: str
    seed: int
    room_half_north_m: float
    room_half_east_m: float
    wall_height_m: float
    obstacles: tuple[Obstacle, ...]
    start_north_m: float
    start_east_m: float
    start_yaw_rad: float
    goal_north_m: float
    goal_east_m: float
    goal_item: str
    goal_image: str
    goal_panel: Obstacle
    posters: tuple[tuple[str, str, float], ...] = ()  # (image, wall "n"/"s"/"e"/"w", offset m)
    #: the expert's path (widest clearance that exists); ``shortest_path_m`` is the true
    #: shortest path at minimum clearance, for SPL
    reference_path_ned: tuple[tuple[float, float], ...] = ()
    shortest_path_m: float = 0.0
    attempt: int = 0
    #: the other candidate goals of a multi-goal layout (`sitl.world.goals`); the goal fields
    #: above are the one this layout flies to (`with_goal` picks another)
    other_goals: tuple[GoalSpot, ...] = ()

    @property
    def start_ned(self) -> tuple[float, float, float]:
        return (self.start_north_m, self.start_east_m, 0.0)

    @property
    def goal_ne(self) -> tuple[float, float]:
        return (self.goal_north_m, self.goal_east_m)

    @property
    def straight_line_m(self) -> float:
        return math.hypot(
            self.goal_north_m - self.start_north_m, self.goal_east_m - self.start_east_m
        )

    def all_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles including the goal panels (everything the vehicle can hit but the walls)."""
        return (*self.obstacles, self.goal_panel, *(g.panel for g in self.other_goals))

    @property
    def goals(self) -> tuple[GoalSpot, ...]:
        """Every candidate goal, this layout's own first."""
        own = GoalSpot(
            self.goal_item, self.goal_image, self.goal_north_m, self.goal_east_m,
            self.goal_panel, self.reference_path_ned, self.shortest_path_m,
        )  # fmt: skip
        return (own, *self.other_goals)

    def with_goal(self, item: str) -> Layout:
        """The same room flown to another of its candidate goals (by item)."""
        goals = self.goals
        chosen = next((g for g in goals if g.item == item), None)
        if chosen is None:
            raise ValueError(f"no {item!r} goal in this layout ({[g.item for g in goals]})")
        return replace(
            self,
            goal_item=chosen.item,
            goal_image=chosen.image,
            goal_north_m=chosen.north_m,
            goal_east_m=chosen.east_m,
            goal_panel=chosen.panel,
            reference_path_ned=chosen.reference_path_ned,
            shortest_path_m=chosen.shortest_path_m,
            other_goals=tuple(g for g in goals if g.item != item),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Layout:
        def obstacle(d: dict[str, Any]) -> Obstacle:
            parts = tuple(Part(**p) for p in d.get("parts", ()))
            return Obstacle(**{**d, "parts": parts})

        return cls(
            **{
                **data,
                "obstacles": tuple(obstacle(o) for o in data["obstacles"]),
                "goal_panel": obstacle(data["goal_panel"]),
                "posters": tuple(tuple(p) for p in data.get("posters", ())),
                "reference_path_ned": tuple(tuple(p) for p in data.get("reference_path_ned", ())),
                "other_goals": tuple(
                    GoalSpot(
                        **{
                            **g,
                            "panel": obstacle(g["panel"]),
                            "reference_path_ned": tuple(
                                tuple(p) for p in g.get("reference_path_ned", ())
                            ),
                        }
                    )
                    for g in data.get("other_goals", ())
                ),
            }
        )


class OccupancyGrid:
    """Cells blocked by obstacles or walls, grown by the vehicle radius plus margin."""

    def __init__(
        self,
        half_north_m: float,
        half_east_m: float,
        obstacles: tuple[Obstacle, ...],
        inflate_m: float,
    ) -> None:
        self.res = GRID_RESOLUTION_M
        self.half_n, self.half_e = half_north_m, half_east_m
        self.north = np.arange(-self.half_n + self.res / 2, self.half_n, self.res)
        self.east = np.arange(-self.half_e + self.res / 2, self.half_e, self.res)
        nn, ee = np.meshgrid(self.north, self.east, indexing="ij")
        blocked = (np.abs(nn) > self.half_n - inflate_m) | (np.abs(ee) > self.half_e - inflate_m)
        for ob in obstacles:
            blocked |= ob.contains(nn, ee, inflate_m)
        self.blocked = blocked

    def cell(self, north: float, east: float) -> tuple[int, int]:
        i = int(np.clip((north + self.half_n) / self.res, 0, len(self.north) - 1))
        j = int(np.clip((east + self.half_e) / self.res, 0, len(self.east) - 1))
        return i, j

    def free(self, north: float, east: float) -> bool:
        return not self.blocked[self.cell(north, east)]

    def segment_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        n = max(2, math.ceil(math.dist(a, b) / (self.res / 2)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            if not self.free(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])):
                return False
        return True


def plan_path(
    grid: OccupancyGrid, start: tuple[float, float], goal: tuple[float, float]
) -> list[tuple[float, float]] | None:
    """Shortest 8-connected grid path (scikit-image's minimum-cost-path search), shortened by
    line-of-sight string pulling so its length approximates the true shortest path."""
    si, gi = grid.cell(*start), grid.cell(*goal)
    if grid.blocked[si] or grid.blocked[gi]:
        return None
    costs = np.where(grid.blocked, np.inf, 1.0)
    try:
        cells, _ = route_through_array(costs, si, gi, fully_connected=True, geometric=True)
    except ValueError:  # no path
        return None
    points = (
        [start] + [(float(grid.north[i]), float(grid.east[j])) for i, j in cells[1:-1]] + [goal]
    )
    pulled = [points[0]]
    k = 0
    while k < len(points) - 1:
        far = len(points) - 1
        while far > k + 1 and not grid.segment_free(points[k], points[far]):
            far -= 1
        pulled.append(points[far])
        k = far
    return pulled


def path_length_m(points: list[tuple[float, float]] | tuple[tuple[float, float], ...]) -> float:
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(points)))


def line_blocked(obstacles: tuple[Obstacle, ...], a: tuple[float, float], b) -> bool:
    """Whether the straight segment a-b crosses any obstacle footprint (uninflated)."""
    t = np.linspace(0.0, 1.0, max(2, int(math.dist(a, b) / 0.02)))
    north, east = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
    return any(bool(ob.contains(north, east).any()) for ob in obstacles)


# --- generators --------------------------------------------------------------------------


_FAMILY = {
    # room half sizes (min, max), start-goal distance (min, max)
    "box": ((3.5, 5.0), (3.0, 7.0)),
    "furniture": ((4.0, 5.0), (4.0, 8.0)),
    "barrier": ((4.5, 5.5), (5.0, 9.5)),
    "partition": ((4.5, 5.5), (5.0, 9.5)),
}

_POSTER_IMAGES = ("hubble", "retina", "ihc", "colorwheel", "cameraman", "coins")


def _sample_start_goal(rng: np.random.Generator, half_n: float, half_e: float, dist: tuple):
    margin = 1.0
    for _ in range(1000):
        start = (
            rng.uniform(-half_n + margin, half_n - margin),
            rng.uniform(-half_e + margin, half_e - margin),
        )
        goal = (
            rng.uniform(-half_n + margin, half_n - margin),
            rng.uniform(-half_e + margin, half_e - margin),
        )
        # keep the panel behind the goal inside the room
        d = math.dist(start, goal)
        if not dist[0] <= d <= dist[1]:
            continue
        u = ((goal[0] - start[0]) / d, (goal[1] - start[1]) / d)
        panel = (goal[0] + u[0] * GOAL_PANEL_OFFSET_M, goal[1] + u[1] * GOAL_PANEL_OFFSET_M)
        reach = PANEL_HALF_WIDTH_M + 0.1  # the whole board, not just its centre, in the room
        if (
            abs(panel[0]) + reach * abs(u[1]) < half_n
            and abs(panel[1]) + reach * abs(u[0]) < half_e
        ):
            return start, goal
    raise RuntimeError("could not place start and goal")  # unreachable for the sizes above


def _clear_of(ob: Obstacle, keep_out: list[tuple[float, float, float]]) -> bool:
    return not any(bool(ob.contains(np.array(n), np.array(e), r)) for n, e, r in keep_out)


def _random_box(rng, i: int, half_n: float, half_e: float) -> Obstacle:
    height = float(rng.choice([rng.uniform(0.5, 1.0), rng.uniform(1.6, 2.6)], p=[0.3, 0.7]))
    return Obstacle(
        kind="box",
        name=f"box_{i}",
        north_m=float(rng.uniform(-half_n + 0.5, half_n - 0.5)),
        east_m=float(rng.uniform(-half_e + 0.5, half_e - 0.5)),
        half_x_m=float(rng.uniform(0.2, 0.6)),
        half_y_m=float(rng.uniform(0.2, 0.6)),
        height_m=height,
        yaw_rad=float(rng.uniform(-math.pi, math.pi)),
    )


def _furniture(rng, i: int, north: float, east: float, yaw: float) -> Obstacle:
    kind = str(
        rng.choice(["table", "chair", "shelf", "cabinet", "lamp"], p=[0.25, 0.25, 0.25, 0.15, 0.1])
    )
    parts: list[Part]
    if kind == "table":
        hx, hy, h = rng.uniform(0.4, 0.8), rng.uniform(0.3, 0.5), rng.uniform(0.7, 0.8)
        leg = 0.03
        parts = [Part(0, 0, h - 0.04, hx, hy, 0.04)]
        parts += [
            Part(sx * (hx - leg), sy * (hy - leg), 0, leg, leg, h - 0.04)
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    elif kind == "chair":
        hx = hy = rng.uniform(0.2, 0.25)
        seat, back, leg = 0.45, rng.uniform(0.9, 1.1), 0.02
        h = back
        parts = [
            Part(0, 0, seat - 0.04, hx, hy, 0.04),
            Part(-hx + 0.02, 0, seat, 0.02, hy, back - seat),
        ]
        parts += [
            Part(sx * (hx - leg), sy * (hy - leg), 0, leg, leg, seat - 0.04)
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    elif kind == "shelf":
        hx, hy, h = rng.uniform(0.15, 0.25), rng.uniform(0.4, 0.8), rng.uniform(1.6, 2.2)
        side = 0.02
        parts = [Part(0, sy * (hy - side), 0, hx, side, h) for sy in (-1, 1)]
        parts.append(Part(-hx + 0.01, 0, 0, 0.01, hy, h))  # back panel
        boards = int(rng.integers(3, 6))
        parts += [Part(0, 0, k * (h - 0.02) / (boards - 1), hx, hy, 0.02) for k in range(boards)]
    elif kind == "cabinet":
        hx, hy, h = rng.uniform(0.25, 0.4), rng.uniform(0.4, 0.7), rng.uniform(1.7, 2.1)
        parts = []  # solid box
    else:  # lamp: base, pole, shade
        hx = hy = 0.2
        h = rng.uniform(1.5, 1.8)
        parts = [
            Part(0, 0, 0, 0.15, 0.15, 0.03),
            Part(0, 0, 0.03, 0.02, 0.02, h - 0.33),
            Part(0, 0, h - 0.3, hx, hy, 0.3),
        ]
    return Obstacle(
        kind=kind,
        name=f"{kind}_{i}",
        north_m=float(north),
        east_m=float(east),
        half_x_m=float(hx),
        half_y_m=float(hy),
        height_m=float(h),
        yaw_rad=float(yaw),
        parts=tuple(Part(*(float(v) for v in asdict(p).values())) for p in parts),
    )


def _wall(
    name: str, a: tuple[float, float], b: tuple[float, float], rng, overlap_m: float = 0.0
) -> Obstacle:
    """A straight wall from a to b, ``overlap_m`` longer at each end; random thickness and
    height (drawn in that order)."""
    yaw = math.atan2(b[1] - a[1], b[0] - a[0])
    return Obstacle(
        kind="wall",
        name=name,
        north_m=float((a[0] + b[0]) / 2),
        east_m=float((a[1] + b[1]) / 2),
        half_x_m=float(math.dist(a, b) / 2 + overlap_m),
        half_y_m=float(rng.uniform(0.05, 0.12)),
        height_m=float(rng.uniform(2.0, 2.8)),
        yaw_rad=float(yaw),
    )


def _barrier_walls(rng, start, goal, half_n, half_e) -> list[Obstacle]:
    """A kinked wall across the start-goal line, longer on one side so a detour exists."""
    d = math.dist(start, goal)
    u = ((goal[0] - start[0]) / d, (goal[1] - start[1]) / d)
    v = (-u[1], u[0])  # to the left of the line when looking along it
    t = rng.uniform(0.4, 0.6)
    cross = (start[0] + u[0] * d * t, start[1] + u[1] * d * t)
    side = rng.choice([-1.0, 1.0])
    reach_a = rng.uniform(0.8, 2.0)  # past the line on the short side
    reach_b = rng.uniform(1.5, 3.5)  # long side
    pts_v = np.sort(
        np.concatenate(
            [[-side * reach_a, side * reach_b], rng.uniform(-reach_a, reach_b, 2) * side]
        )
    )
    walls = []
    prev = None
    for k, s_v in enumerate(pts_v):
        s_u = rng.uniform(-0.6, 0.6)  # kinks along the line direction
        p = (cross[0] + v[0] * s_v + u[0] * s_u, cross[1] + v[1] * s_v + u[1] * s_u)
        # a wall may run into the room's wall, never through it
        p = (
            float(np.clip(p[0], -half_n + 0.2, half_n - 0.2)),
            float(np.clip(p[1], -half_e + 0.2, half_e - 0.2)),
        )
        if prev is not None:
            walls.append(_wall(f"barrier_{k}", prev, p, rng, overlap_m=0.05))  # joints overlap
        prev = p
    return walls


def _partition_walls(rng, start, goal, half_n, half_e) -> list[Obstacle]:
    """A straight wall across the start-goal line, axis-aligned with the room: either a full
    partition with a doorway (1.0-1.8 m) somewhere along it, or a wall jutting from one room
    wall and leaving a gap at the other end."""
    mid = ((start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2)
    # the wall runs across the dominant direction of travel
    along_east = abs(goal[0] - start[0]) >= abs(goal[1] - start[1])
    t = rng.uniform(-0.5, 0.5)
    span = (half_e if along_east else half_n) - 1e-3  # flush with the room wall, not past it
    door = rng.uniform(1.0, 1.8)
    door_c = rng.uniform(-span + 0.2 + door / 2, span - 0.2 - door / 2)
    if rng.random() < 0.5:  # full partition with a doorway
        pieces = [(-span, door_c - door / 2), (door_c + door / 2, span)]
    elif rng.random() < 0.5:  # jutting from one room wall, gap at the other
        pieces = [(-span, door_c + door / 2)]
    else:
        pieces = [(door_c - door / 2, span)]
    walls = []
    for k, (lo, hi) in enumerate(pieces):
        if hi - lo < 0.3:
            continue
        if along_east:
            c = mid[0] + t
            a, b = (c, lo), (c, hi)
        else:
            c = mid[1] + t
            a, b = (lo, c), (hi, c)
        walls.append(_wall(f"partition_{k}", a, b, rng))
    return walls


def plan_reference_path(
    half_n: float, half_e: float, obstacles: tuple[Obstacle, ...], start, goal, shortest_m: float
) -> list[tuple[float, float]] | None:
    """The path with the widest clearance of REFERENCE_CLEARANCES_M that exists and is at
    most REFERENCE_DETOUR longer than the shortest one (a pilot takes the near gap, just not
    by a hair); None when no wider path qualifies."""
    for clearance in REFERENCE_CLEARANCES_M:
        path = plan_path(OccupancyGrid(half_n, half_e, obstacles, clearance), start, goal)
        if path is not None and path_length_m(path) <= REFERENCE_DETOUR * shortest_m:
            return path
    return None


def plan_expert_paths(
    half_n: float,
    half_e: float,
    obstacles: tuple[Obstacle, ...],
    start: tuple[float, float],
    goal: tuple[float, float],
    inflate_m: float = VEHICLE_RADIUS_M + PATH_MARGIN_M,
) -> tuple[float, list[tuple[float, float]]] | None:
    """(length of the shortest path at clearance ``inflate_m``, the expert's reference path),
    or None when no path exists at that clearance."""
    path = plan_path(OccupancyGrid(half_n, half_e, obstacles, inflate_m), start, goal)
    if path is None:
        return None
    shortest_m = path_length_m(path)
    reference = plan_reference_path(half_n, half_e, obstacles, start, goal, shortest_m)
    return shortest_m, reference or path


def _attempt(scenario: str, seed: int, attempt: int) -> Layout | None:
    family_index = SCENARIOS.index(scenario)
    rng = np.random.default_rng(np.random.SeedSequence([seed, family_index, attempt]))
    (room_lo, room_hi), dist = _FAMILY[scenario]
    half_n, half_e = float(rng.uniform(room_lo, room_hi)), float(rng.uniform(room_lo, room_hi))
    start, goal = _sample_start_goal(rng, half_n, half_e, dist)
    d = math.dist(start, goal)
    u = ((goal[0] - start[0]) / d, (goal[1] - start[1]) / d)
    bearing = math.atan2(u[1], u[0])
    panel_c = (goal[0] + u[0] * GOAL_PANEL_OFFSET_M, goal[1] + u[1] * GOAL_PANEL_OFFSET_M)
    # The panel's face looks back along the line (its local x points at the start).
    panel = Obstacle(
        kind="goal_panel",
        name="goal_panel",
        north_m=float(panel_c[0]),
        east_m=float(panel_c[1]),
        half_x_m=0.04,
        half_y_m=PANEL_HALF_WIDTH_M,
        height_m=2.0,
        yaw_rad=float(bearing + math.pi),
    )
    keep_out = [(start[0], start[1], 0.9), (goal[0], goal[1], 0.8)]
    obstacles: list[Obstacle] = []
    if scenario == "barrier":
        obstacles += _barrier_walls(rng, start, goal, half_n, half_e)
        n_extra = int(rng.integers(1, 4))
    elif scenario == "partition":
        obstacles += _partition_walls(rng, start, goal, half_n, half_e)
        n_extra = int(rng.integers(1, 4))
    else:
        n_extra = int(rng.integers(3, 7)) if scenario == "box" else int(rng.integers(9, 15))
    tries = 0
    placed = 0
    while placed < n_extra and tries < 200:
        tries += 1
        if scenario == "furniture":
            # furniture likes walls: half of it stands against one, facing the room
            if rng.random() < 0.5:
                wall = int(rng.integers(4))
                along = rng.uniform(-1, 1)
                n_, e_, yaw = [
                    (half_n - 0.35, along * (half_e - 0.6), math.pi),
                    (-half_n + 0.35, along * (half_e - 0.6), 0.0),
                    (along * (half_n - 0.6), half_e - 0.35, -math.pi / 2),
                    (along * (half_n - 0.6), -half_e + 0.35, math.pi / 2),
                ][wall]
                yaw += rng.normal(0, 0.05)
            else:
                n_ = rng.uniform(-half_n + 0.6, half_n - 0.6)
                e_ = rng.uniform(-half_e + 0.6, half_e - 0.6)
                yaw = rng.uniform(-math.pi, math.pi)
            ob = _furniture(rng, placed, n_, e_, yaw)
        else:
            ob = _random_box(rng, placed, half_n, half_e)
        corners = ob.footprint_ned()
        inside = (np.abs(corners[:, 0]) < half_n - 0.02).all() and (
            np.abs(corners[:, 1]) < half_e - 0.02
        ).all()
        overlaps = any(
            bool(ob.contains(*other.footprint_ned().T).any() or other.contains(*corners.T).any())
            for other in [*obstacles, panel]
        )
        if inside and not overlaps and _clear_of(ob, keep_out):
            obstacles.append(ob)
            placed += 1
    all_obs = (*obstacles, panel)
    if scenario in ("barrier", "partition") and not line_blocked(tuple(obstacles), start, goal):
        return None
    if any(
        ob.contains(np.array(p[0]), np.array(p[1]), VEHICLE_RADIUS_M + PATH_MARGIN_M)
        for ob in all_obs
        for p in (start, goal)
    ):
        return None
    planned = plan_expert_paths(half_n, half_e, all_obs, start, goal)
    if planned is None:
        return None
    shortest_m, reference = planned
    items = sorted(GOAL_ITEMS)
    item = items[int(rng.integers(len(items)))]
    posters = []
    for wall in rng.permutation(["n", "s", "e", "w"])[: int(rng.integers(1, 4))]:
        half = half_e if wall in ("n", "s") else half_n
        posters.append(
            (
                str(rng.choice(_POSTER_IMAGES)),
                str(wall),
                float(rng.uniform(-half + 1.0, half - 1.0)),
            )
        )
    yaw = (
        bearing + rng.uniform(-0.4, 0.4)
        if scenario not in ("barrier", "partition")
        else bearing + rng.uniform(-0.2, 0.2)
    )
    return Layout(
        scenario=scenario,
        seed=seed,
        room_half_north_m=half_n,
        room_half_east_m=half_e,
        wall_height_m=3.0,
        obstacles=tuple(obstacles),
        start_north_m=float(start[0]),
        start_east_m=float(start[1]),
        start_yaw_rad=float(math.remainder(yaw, 2 * math.pi)),
        goal_north_m=float(goal[0]),
        goal_east_m=float(goal[1]),
        goal_item=item,
        goal_image=GOAL_ITEMS[item],
        goal_panel=panel,
        posters=tuple(posters),
        reference_path_ned=tuple((float(n), float(e)) for n, e in reference),
        shortest_path_m=shortest_m,
        attempt=attempt,
    )


def generate_layout(scenario: str, seed: int, goals: int = 1) -> Layout:
    """The layout for (scenario, seed); identical on every call and machine. With ``goals`` > 1
    it has that many candidate goals (`sitl.world.goals`); one goal is the layout as always."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    for attempt in range(200):
        layout = _attempt(scenario, int(seed), attempt)
        if layout is not None:
            if goals > 1:
                from sitl.world.goals import add_goals

                return add_goals(layout, goals)
            return layout
    raise RuntimeError(f"no valid {scenario} layout for seed {seed} after 200 attempts")
