"""Obstacles of a scene: scripted motions for spheres, static cylinders and boxes.

Dynamic obstacles are spheres (paper §6); static ones are cylinders or boxes. A motion is
a small dataclass with ``position_at(t)`` and ``velocity_at(t)`` (world frame W, [m],
[m/s], t in [s] of simulated time); the YAML tag of the class selects it, e.g.
``motion: !BackAndForth {a: [0, 3, 0.15], b: [0, 6, 0.15], speed: 2.0}``. A new motion
is one more class in ``Motion``; neither the controller nor the station changes.

Two more optional methods:

- ``threats() -> list[Threat]``: the time windows in which the motion is an attack (a
  thrown ball's flight, a pole's stab or swing); the monitor reports each one (closest
  approach, EE deviation, recovery). Motions without it (a ball sweeping back and forth)
  are continuous hazards, not counted threats.
- ``realize(rng, speed) -> Motion``: a *randomized* motion (``Thrown``, ``PoleAttack``)
  draws its concrete motion (``Ballistic``, ``Stab``, ``Swing``) from the run's seed; the
  scenario written to a run folder holds the drawn motion, so a run can be replayed.
- ``resolve(t, p_WE, v_WE, clearance) -> Motion``: a *reactive* motion (``AimedThrow``,
  drawn by ``ThrowAtRobot``) is aimed at the robot as it is at the launch; the sim
  station resolves it then from the true robot state (``station.ScriptedObstacles``), and
  each threat's report in metrics.json holds the launch point and aim it got.

A sphere that is not in the scene (a ball before it is thrown and after it has landed)
is at ``ABSENT_POSITION``, below the floor: no distance query reaches it and motion
capture does not see it (NaN).
"""


import dataclasses as dc
import math
import typing

import numpy as np

from sewb_drake.errors import ScenarioError

Vec3 = list[float]

ABSENT_POSITION = (0.0, 0.0, -100.0)  # where a sphere not in the scene is kept [m]
_ABSENT_BELOW_Z = -50.0
GRAVITY = 9.81  # [m/s^2]


def is_absent(p: np.ndarray) -> np.ndarray:
    """Rows of p (..., 3) that are spheres out of the scene (at ``ABSENT_POSITION``)."""
    return np.asarray(p)[..., 2] < _ABSENT_BELOW_Z


@dc.dataclass
class Threat:
    """One attack: ``kind`` ('throw', 'stab', 'swing'), its window [s], aim point in W [m]
    and the obstacle's speed there [m/s]."""

    kind: str
    start_s: float
    end_s: float
    aim: Vec3 | None = None
    speed_m_s: float | None = None


def threats_of(motion) -> list[Threat]:
    return motion.threats() if hasattr(motion, "threats") else []


def _vec3(value, field: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ScenarioError(f"{field} = {value!r}: expected three finite numbers [m]")
    return v


def _finite(value: float, field: str) -> None:
    if not math.isfinite(value):
        raise ScenarioError(f"{field} = {value!r}: expected a finite number")


def _positive(value: float, field: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ScenarioError(f"{field} = {value!r}: expected a finite number > 0")


@dc.dataclass
class Stationary:
    """Holds still at ``position`` [m]."""

    position: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, where: str) -> None:
        _vec3(self.position, f"{where}.position")

    def position_at(self, t: float) -> np.ndarray:
        return np.asarray(self.position, dtype=float)

    def velocity_at(self, t: float) -> np.ndarray:
        return np.zeros(3)


@dc.dataclass
class Straight:
    """p(t) = start + velocity * (t - start_time_s) for t >= start_time_s, else start."""

    start: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])  # [m/s]
    start_time_s: float = 0.0

    def validate(self, where: str) -> None:
        _vec3(self.start, f"{where}.start")
        _vec3(self.velocity, f"{where}.velocity")
        _finite(self.start_time_s, f"{where}.start_time_s")

    def position_at(self, t: float) -> np.ndarray:
        tau = max(0.0, t - self.start_time_s)
        return np.asarray(self.start, float) + np.asarray(self.velocity, float) * tau

    def velocity_at(self, t: float) -> np.ndarray:
        if t < self.start_time_s:
            return np.zeros(3)
        return np.asarray(self.velocity, dtype=float)


@dc.dataclass
class BackAndForth:
    """Moves from ``a`` to ``b`` and back at constant ``speed`` [m/s], forever.

    ``phase_s`` shifts the start along the cycle [s] (0: at ``a``, heading to ``b``).
    """

    a: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    b: Vec3 = dc.field(default_factory=lambda: [1.0, 0.0, 0.0])
    speed: float = 1.0
    phase_s: float = 0.0

    def validate(self, where: str) -> None:
        a, b = _vec3(self.a, f"{where}.a"), _vec3(self.b, f"{where}.b")
        _positive(self.speed, f"{where}.speed")
        _finite(self.phase_s, f"{where}.phase_s")
        if np.linalg.norm(b - a) < 1e-9:
            raise ScenarioError(f"{where}.b = {self.b}: expected another point than a "
                                f"(a segment)")

    def _segment(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(a, b - a, |b - a|, the unit direction), made again only when a or b changed
        (the station reads them at every step; not to be written to)."""
        key = (*self.a, *self.b)
        cached = self.__dict__.get("_segment_cache")
        if cached is None or cached[0] != key:
            a = np.asarray(self.a, float)
            ab = np.asarray(self.b, float) - a
            length = float(np.linalg.norm(ab))
            cached = (key, a, ab, length, ab / length)
            self.__dict__["_segment_cache"] = cached
        return cached[1:]

    def _leg(self, t: float) -> float:
        """The leg's fraction: 0 to 1 from a to b, 1 to 2 back."""
        _, _, length, _ = self._segment()
        period = 2 * length / self.speed
        return ((t + self.phase_s) % period) * self.speed / length

    def position_at(self, t: float) -> np.ndarray:
        s = self._leg(t)
        a, ab, _, _ = self._segment()
        frac = s if s <= 1 else 2 - s
        return a + frac * ab

    def velocity_at(self, t: float) -> np.ndarray:
        s = self._leg(t)
        _, _, _, direction = self._segment()
        return direction * self.speed * (1 if s <= 1 else -1)


@dc.dataclass
class Waypoints:
    """Piecewise-straight path through ``points`` at constant ``speed`` [m/s].

    Starts at ``start_time_s`` [s]; at the end it holds still, or with ``loop`` goes back to
    the first point and repeats.
    """

    points: list[Vec3] = dc.field(default_factory=list)
    speed: float = 1.0
    start_time_s: float = 0.0
    loop: bool = False

    def validate(self, where: str) -> None:
        if len(self.points) < 2:
            raise ScenarioError(f"{where}.points = {self.points}: expected at least 2 points")
        for i, p in enumerate(self.points):
            _vec3(p, f"{where}.points[{i}]")
        _positive(self.speed, f"{where}.speed")
        _finite(self.start_time_s, f"{where}.start_time_s")

    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.asarray(self.points, dtype=float)
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return pts, lengths

    def _locate(self, t: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
        pts, lengths = self._segments()
        s = max(0.0, t - self.start_time_s) * self.speed
        total = float(lengths.sum())
        if self.loop and total > 0:
            s %= total
        elif s >= total:
            return pts[-2], pts[-1], 1.0, True
        for k, seg in enumerate(lengths):
            if s <= seg or k == len(lengths) - 1:
                return pts[k], pts[k + 1], (s / seg if seg > 0 else 1.0), False
            s -= seg
        return pts[-2], pts[-1], 1.0, True

    def position_at(self, t: float) -> np.ndarray:
        p0, p1, frac, _ = self._locate(t)
        return p0 + frac * (p1 - p0)

    def velocity_at(self, t: float) -> np.ndarray:
        p0, p1, _, done = self._locate(t)
        length = float(np.linalg.norm(p1 - p0))
        if done or t < self.start_time_s or length == 0:
            return np.zeros(3)
        return (p1 - p0) / length * self.speed


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@dc.dataclass
class Ballistic:
    """A thrown ball in free flight (no drag).

    p(t) = p0 + v0 tau - g tau^2 / 2 z, tau = t - ``launch_time_s``, g = ``gravity``
    [m/s^2]. The ball is in the scene from its launch until its centre drops below
    ``end_height_m`` (it has landed and rolled away); before and after it is absent.
    """

    launch_position: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])  # p0 [m]
    launch_velocity: Vec3 = dc.field(default_factory=lambda: [1.0, 0.0, 2.0])  # v0 [m/s]
    launch_time_s: float = 0.0
    gravity: float = GRAVITY
    end_height_m: float = 0.1
    aim: Vec3 | None = None  # the point it was thrown at (for the report only) [m]
    aim_time_s: float | None = None  # when it passes there [s]

    def validate(self, where: str) -> None:
        p0 = _vec3(self.launch_position, f"{where}.launch_position")
        _vec3(self.launch_velocity, f"{where}.launch_velocity")
        _finite(self.launch_time_s, f"{where}.launch_time_s")
        _positive(self.gravity, f"{where}.gravity")
        _finite(self.end_height_m, f"{where}.end_height_m")
        if p0[2] <= self.end_height_m:
            raise ScenarioError(f"{where}.launch_position = {self.launch_position}: expected "
                                f"z above end_height_m = {self.end_height_m} [m]")

    def flight_time_s(self) -> float:
        """tau at which the centre falls through ``end_height_m``."""
        z0, vz, g = self.launch_position[2], self.launch_velocity[2], self.gravity
        return (vz + math.sqrt(vz * vz + 2 * g * (z0 - self.end_height_m))) / g

    def _tau(self, t: float) -> float | None:
        tau = t - self.launch_time_s
        return tau if 0.0 <= tau <= self.flight_time_s() else None

    def position_at(self, t: float) -> np.ndarray:
        tau = self._tau(t)
        if tau is None:
            return np.array(ABSENT_POSITION)
        p = np.asarray(self.launch_position, float) + np.asarray(self.launch_velocity) * tau
        p[2] -= 0.5 * self.gravity * tau * tau
        return p

    def velocity_at(self, t: float) -> np.ndarray:
        tau = self._tau(t)
        if tau is None:
            return np.zeros(3)
        v = np.asarray(self.launch_velocity, float).copy()
        v[2] -= self.gravity * tau
        return v

    def threats(self) -> list[Threat]:
        end = self.launch_time_s + self.flight_time_s()
        speed = (float(np.linalg.norm(self.velocity_at(self.aim_time_s)))
                 if self.aim_time_s is not None else None)
        return [Threat("throw", self.launch_time_s, end, self.aim, speed)]


@dc.dataclass
class Stab:
    """A thrust with a hand-held pole: the tip rests at ``rest``; from ``start_time_s`` it
    moves straight through ``aim`` to ``overshoot_m`` beyond it at ``speed`` [m/s], holds
    there ``hold_s``, and goes back to ``rest`` at ``retract_speed`` (default: ``speed``).
    The pole lies along the thrust: its shaft runs ``shaft_length_m`` back from the tip to
    the person's front hand (:meth:`shaft_end_at`)."""

    rest: Vec3 = dc.field(default_factory=lambda: [1.5, 0.0, 1.0])  # [m]
    aim: Vec3 = dc.field(default_factory=lambda: [0.5, 0.0, 1.0])  # [m]
    speed: float = 1.5
    start_time_s: float = 1.0
    overshoot_m: float = 0.1
    hold_s: float = 0.2
    retract_speed: float | None = None
    shaft_length_m: float = 1.0

    def validate(self, where: str) -> None:
        _positive(self.shaft_length_m, f"{where}.shaft_length_m")
        rest, aim = _vec3(self.rest, f"{where}.rest"), _vec3(self.aim, f"{where}.aim")
        if np.linalg.norm(aim - rest) < 1e-6:
            raise ScenarioError(f"{where}.aim = {self.aim}: expected another point than rest")
        _positive(self.speed, f"{where}.speed")
        _finite(self.start_time_s, f"{where}.start_time_s")
        if not (math.isfinite(self.overshoot_m) and self.overshoot_m >= 0):
            raise ScenarioError(f"{where}.overshoot_m = {self.overshoot_m}: expected >= 0 [m]")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ScenarioError(f"{where}.hold_s = {self.hold_s}: expected >= 0 [s]")
        if self.retract_speed is not None:
            _positive(self.retract_speed, f"{where}.retract_speed")

    @property
    def _retract(self) -> float:
        return self.retract_speed or self.speed

    def _path(self) -> tuple[np.ndarray, np.ndarray, float, float, float, float]:
        rest = np.asarray(self.rest, float)
        direction = _unit(np.asarray(self.aim, float) - rest)
        length = float(np.linalg.norm(np.asarray(self.aim) - rest)) + self.overshoot_m
        t1 = self.start_time_s + length / self.speed  # at the far end
        t2 = t1 + self.hold_s  # retraction starts
        t3 = t2 + length / self._retract  # back at rest
        return rest, direction, length, t1, t2, t3

    def position_at(self, t: float) -> np.ndarray:
        rest, direction, length, t1, t2, t3 = self._path()
        if t <= self.start_time_s or t >= t3:
            s = 0.0
        elif t < t1:
            s = (t - self.start_time_s) * self.speed
        elif t < t2:
            s = length
        else:
            s = length - (t - t2) * self._retract
        return rest + s * direction

    def velocity_at(self, t: float) -> np.ndarray:
        _, direction, _, t1, t2, t3 = self._path()
        if self.start_time_s < t < t1:
            return direction * self.speed
        if t2 <= t < t3:
            return -direction * self._retract
        return np.zeros(3)

    def shaft_end_at(self, t: float) -> np.ndarray:
        """Where the shaft ends, at the person's front hand [m]: behind the tip along the
        thrust."""
        return self.position_at(t) - self.shaft_length_m * self._path()[1]

    def shaft_end_velocity_at(self, t: float) -> np.ndarray:
        return self.velocity_at(t)  # the whole pole moves with the thrust

    def threats(self) -> list[Threat]:
        return [Threat("stab", self.start_time_s, self._path()[5], list(self.aim), self.speed)]


@dc.dataclass
class Swing:
    """A pole swung in an arc: the tip runs on the circle about the axis through ``pivot``
    along ``axis`` that passes through ``aim``, over ``sweep_deg`` centred on the aim, at a
    tip speed ``speed`` [m/s], from ``start_time_s``; before, it waits at the arc's start.
    After the arc the person pulls the pole back: the tip moves ``withdraw_m`` further
    away from the aim at ``withdraw_speed`` [m/s] and stays there. The shaft runs from the
    tip to the hands at ``pivot`` (:meth:`shaft_end_at`), which the withdrawal moves too."""

    pivot: Vec3 = dc.field(default_factory=lambda: [1.5, 0.0, 1.0])  # the hands [m]
    aim: Vec3 = dc.field(default_factory=lambda: [0.5, 0.0, 1.0])  # [m]
    axis: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])  # rotation axis in W
    sweep_deg: float = 90.0
    speed: float = 1.5
    start_time_s: float = 1.0
    withdraw_m: float = 0.0
    withdraw_speed: float = 0.75

    def validate(self, where: str) -> None:
        _vec3(self.pivot, f"{where}.pivot"), _vec3(self.aim, f"{where}.aim")
        if np.linalg.norm(_vec3(self.axis, f"{where}.axis")) < 1e-9:
            raise ScenarioError(f"{where}.axis = {self.axis}: expected a non-zero vector")
        if self._circle()[1] < 0.05:
            raise ScenarioError(f"{where}: aim {self.aim} is {self._circle()[1]:.3f} m from "
                                f"the axis through pivot {self.pivot}; expected >= 0.05 m")
        if not (math.isfinite(self.sweep_deg) and 0 < self.sweep_deg < 360):
            raise ScenarioError(f"{where}.sweep_deg = {self.sweep_deg}: expected in (0, 360)")
        _positive(self.speed, f"{where}.speed")
        _finite(self.start_time_s, f"{where}.start_time_s")
        if not (math.isfinite(self.withdraw_m) and self.withdraw_m >= 0):
            raise ScenarioError(f"{where}.withdraw_m = {self.withdraw_m}: expected >= 0 [m]")
        _positive(self.withdraw_speed, f"{where}.withdraw_speed")

    def _circle(self) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        a = _unit(np.asarray(self.axis, float))
        pivot, aim = np.asarray(self.pivot, float), np.asarray(self.aim, float)
        centre = pivot + ((aim - pivot) @ a) * a
        radius = float(np.linalg.norm(aim - centre))
        e1 = (aim - centre) / radius if radius > 0 else np.zeros(3)
        return centre, radius, e1, np.cross(a, e1)

    def _on_arc(self, theta: float) -> np.ndarray:
        centre, radius, e1, e2 = self._circle()
        return centre + radius * (math.cos(theta) * e1 + math.sin(theta) * e2)

    def _times(self) -> tuple[float, float]:
        """End of the arc and end of the withdrawal [s]."""
        t1 = self.start_time_s + math.radians(self.sweep_deg) * self._circle()[1] / self.speed
        return t1, t1 + self.withdraw_m / self.withdraw_speed

    def _withdraw_direction(self) -> np.ndarray:
        end = self._on_arc(math.radians(self.sweep_deg) / 2)
        return _unit(end - np.asarray(self.aim, float))

    def position_at(self, t: float) -> np.ndarray:
        half = math.radians(self.sweep_deg) / 2
        t1, _ = self._times()
        if t <= t1:
            omega = self.speed / self._circle()[1]
            return self._on_arc(-half + max(0.0, t - self.start_time_s) * omega)
        s = min(self.withdraw_m, (t - t1) * self.withdraw_speed)
        return self._on_arc(half) + s * self._withdraw_direction()

    def velocity_at(self, t: float) -> np.ndarray:
        _, radius, e1, e2 = self._circle()
        t1, t2 = self._times()
        if self.start_time_s < t < t1:
            theta = (-math.radians(self.sweep_deg) / 2
                     + (t - self.start_time_s) * self.speed / radius)
            return self.speed * (-math.sin(theta) * e1 + math.cos(theta) * e2)
        if t1 <= t < t2:
            return self.withdraw_speed * self._withdraw_direction()
        return np.zeros(3)

    @property
    def shaft_length_m(self) -> float:
        """The pole from the tip to the hands [m] (the tip's distance from the pivot)."""
        return float(np.linalg.norm(np.asarray(self.aim, float) - np.asarray(self.pivot, float)))

    def shaft_end_at(self, t: float) -> np.ndarray:
        """The hands [m]: the pivot, and pulled back with the tip after the arc."""
        t1, _ = self._times()
        s = min(self.withdraw_m, max(0.0, t - t1) * self.withdraw_speed)
        return np.asarray(self.pivot, float) + s * self._withdraw_direction()

    def shaft_end_velocity_at(self, t: float) -> np.ndarray:
        t1, t2 = self._times()
        return self.withdraw_speed * self._withdraw_direction() if t1 <= t < t2 else np.zeros(3)

    def threats(self) -> list[Threat]:
        return [Threat("swing", self.start_time_s, self._times()[1], list(self.aim),
                       self.speed)]


@dc.dataclass
class ShaftEnd:
    """The far end of a pole's shaft, where the person holds it: a second marker on the
    pole whose tip is the obstacle named ``pole`` (its motion a ``Stab``, ``Swing`` or
    ``PoleAttack``).

    The obstacle with this motion (kind ``"shaft"``) is tracked at this end like any
    marker; the world models give it a capsule of its radius from the pole's tip to it,
    ``length_m`` long (None: the pole motion's ``shaft_length_m``). Its positions come from
    the pole's motion (the sim station computes them); on its own it is absent.
    """

    pole: str = ""
    length_m: float | None = None

    def validate(self, where: str) -> None:
        if not self.pole:
            raise ScenarioError(f"{where}.pole = {self.pole!r}: expected the name of the "
                                "pole obstacle whose shaft this is")
        if self.length_m is not None:
            _positive(self.length_m, f"{where}.length_m")

    def position_at(self, t: float) -> np.ndarray:  # on its own: not in the scene
        return np.array(ABSENT_POSITION)

    def velocity_at(self, t: float) -> np.ndarray:
        return np.zeros(3)


@dc.dataclass
class Region:
    """An axis-aligned box in W, [low, high] per axis [m]; points are drawn uniformly."""

    low: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    high: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, where: str) -> None:
        low, high = _vec3(self.low, f"{where}.low"), _vec3(self.high, f"{where}.high")
        if np.any(high < low):
            raise ScenarioError(f"{where}: high {self.high} below low {self.low}; expected "
                                "low <= high per axis")

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(np.asarray(self.low, float), np.asarray(self.high, float))


def _interval(value: list[float], where: str, low: float = -math.inf) -> None:
    if len(value) != 2 or not all(map(math.isfinite, value)) or value[0] > value[1] \
            or value[0] < low:
        raise ScenarioError(f"{where} = {value}: expected [low, high] with "
                            f"{low if low > -math.inf else '-inf'} <= low <= high")


def _draw(rng: np.random.Generator, interval: list[float]) -> float:
    return float(rng.uniform(interval[0], interval[1]))


@dc.dataclass
class Thrown:
    """A ball thrown at the robot, drawn from the run's seed, realized as a ``Ballistic``.

    The draw: a launch point (the thrower's hand) uniform in ``launch``, an aim point
    uniform in ``aim``, a horizontal speed uniform in ``speed_range`` [m/s] and the time
    the ball passes the aim point uniform in ``arrival_time_range_s`` [s] (later if the
    throw would have to start before t = 0). The flight
    through both points follows: T = (horizontal distance) / speed, v0 = (p_aim - p_launch
    + g T^2 / 2 z) / T. The horizontal speed is constant in flight; gravity adds the
    vertical part (a ball lobbed over 2 m at 2 m/s comes down at about 5 m/s): each
    threat's report has the speed at the aim point.
    """

    launch: Region = dc.field(default_factory=Region)
    aim: Region = dc.field(default_factory=Region)
    speed_range: list[float] = dc.field(default_factory=lambda: [1.5, 2.0])
    arrival_time_range_s: list[float] = dc.field(default_factory=lambda: [1.0, 5.0])
    gravity: float = GRAVITY
    end_height_m: float = 0.1

    def validate(self, where: str) -> None:
        self.launch.validate(f"{where}.launch")
        self.aim.validate(f"{where}.aim")
        _interval(self.speed_range, f"{where}.speed_range", 1e-3)
        _interval(self.arrival_time_range_s, f"{where}.arrival_time_range_s")
        _positive(self.gravity, f"{where}.gravity")
        if min(self.launch.low[2], self.aim.low[2]) <= self.end_height_m:
            raise ScenarioError(f"{where}: launch.low and aim.low must have z above "
                                f"end_height_m = {self.end_height_m} [m]")

    def realize(self, rng: np.random.Generator, speed: float | None = None) -> Ballistic:
        p0, aim = self.launch.sample(rng), self.aim.sample(rng)
        s = speed if speed is not None else _draw(rng, self.speed_range)
        arrival = _draw(rng, self.arrival_time_range_s)
        distance = float(np.linalg.norm((aim - p0)[:2]))
        if distance < 0.1:
            raise ScenarioError(f"Thrown: launch point {p0.round(3).tolist()} is "
                                f"{distance:.3f} m from the aim {aim.round(3).tolist()} "
                                "horizontally; expected launch and aim regions apart")
        flight = distance / s
        arrival = max(arrival, flight)  # thrown at t >= 0
        v0 = (aim - p0) / flight
        v0[2] += 0.5 * self.gravity * flight
        return Ballistic(launch_position=p0.tolist(), launch_velocity=v0.tolist(),
                         launch_time_s=arrival - flight, gravity=self.gravity,
                         end_height_m=self.end_height_m, aim=aim.tolist(),
                         aim_time_s=arrival)


def _approach_velocity(speed: float, yaw: float, descent: float) -> np.ndarray:
    """The velocity of a ball coming from yaw (W; 0: from +x) and descending at ``descent``
    [rad] below level, at ``speed`` [m/s]."""
    return speed * np.array([-math.cos(yaw) * math.cos(descent),
                             -math.sin(yaw) * math.cos(descent), -math.sin(descent)])


def _flight_from_hand(aim_z: float, v_aim_z: float, flight: float, min_height: float,
                      g: float) -> float:
    """``flight`` [s], shortened so that the hand is at least ``min_height`` [m] up:
    z0(T) = z_aim - v_aim_z T - g T^2 / 2 >= min_height."""
    b, c = v_aim_z, min_height - aim_z
    return min(flight, (-b + math.sqrt(max(b * b - 2 * g * c, 0.0))) / g)


def _launch(aim: np.ndarray, v_aim: np.ndarray, flight: float, g: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """The launch point and velocity of a ball that passes ``aim`` at ``v_aim`` after
    ``flight`` [s] under gravity ``g``."""
    up = np.array([0.0, 0.0, 1.0])
    return aim - v_aim * flight - 0.5 * g * flight * flight * up, v_aim + g * flight * up


@dc.dataclass
class Tossed:
    """A ball tossed at the robot so that it *arrives* at a given speed, drawn from the
    run's seed, realized as a ``Ballistic``.

    The draw: an aim point uniform in ``aim``; the ball's speed at the aim point uniform in
    ``speed_range`` [m/s] (what the robot has to get away from: the paper's "balls at up
    to 2 m/s"); the direction it comes from, yaw uniform in ``approach_yaw_deg`` (W; 0:
    from +x, flying towards -x); its angle of descent there uniform in ``descent_deg``
    (0: level, at the top of its arc; > 0: falling); the flight time uniform in
    ``flight_time_range_s`` [s] (shortened if the hand would be below
    ``min_launch_height_m``); the time it passes the aim uniform in
    ``arrival_time_range_s`` [s]. The launch point follows from the ballistics: a ball
    that reaches the robot at 2 m/s left the hand about a metre away and lower (gravity
    allows no slower arrival from farther away: from a distance D at the same height a
    ball arrives at no less than sqrt(g D)).
    """

    aim: Region = dc.field(default_factory=Region)
    speed_range: list[float] = dc.field(default_factory=lambda: [1.5, 2.0])
    approach_yaw_deg: list[float] = dc.field(default_factory=lambda: [0.0, 360.0])
    descent_deg: list[float] = dc.field(default_factory=lambda: [0.0, 20.0])
    flight_time_range_s: list[float] = dc.field(default_factory=lambda: [0.4, 0.6])
    arrival_time_range_s: list[float] = dc.field(default_factory=lambda: [1.0, 5.0])
    min_launch_height_m: float = 0.5
    gravity: float = GRAVITY
    end_height_m: float = 0.1

    def validate(self, where: str) -> None:
        self.aim.validate(f"{where}.aim")
        _interval(self.speed_range, f"{where}.speed_range", 1e-3)
        _interval(self.approach_yaw_deg, f"{where}.approach_yaw_deg")
        _interval(self.descent_deg, f"{where}.descent_deg", -89.0)
        if self.descent_deg[1] > 89.0:
            raise ScenarioError(f"{where}.descent_deg = {self.descent_deg}: expected <= 89")
        _interval(self.flight_time_range_s, f"{where}.flight_time_range_s", 1e-3)
        _interval(self.arrival_time_range_s, f"{where}.arrival_time_range_s")
        _positive(self.gravity, f"{where}.gravity")
        if self.aim.low[2] <= max(self.min_launch_height_m, self.end_height_m):
            raise ScenarioError(f"{where}.aim.low = {self.aim.low}: expected z above "
                                f"min_launch_height_m = {self.min_launch_height_m} [m]")

    def realize(self, rng: np.random.Generator, speed: float | None = None) -> Ballistic:
        aim = self.aim.sample(rng)
        s = speed if speed is not None else _draw(rng, self.speed_range)
        yaw = math.radians(_draw(rng, self.approach_yaw_deg))
        gamma = math.radians(_draw(rng, self.descent_deg))
        flight = _draw(rng, self.flight_time_range_s)
        arrival = _draw(rng, self.arrival_time_range_s)
        v_aim = _approach_velocity(s, yaw, gamma)
        g = self.gravity
        flight = _flight_from_hand(aim[2], v_aim[2], flight, self.min_launch_height_m, g)
        arrival = max(arrival, flight)  # thrown at t >= 0
        p0, v0 = _launch(aim, v_aim, flight, g)
        return Ballistic(launch_position=p0.tolist(), launch_velocity=v0.tolist(),
                         launch_time_s=arrival - flight, gravity=g,
                         end_height_m=self.end_height_m, aim=aim.tolist(),
                         aim_time_s=arrival)


AIM_RAISE_STEP_M = 0.05  # AimedThrow: the aim goes up in these steps [m]


@dc.dataclass
class NoThrow:
    """A throw that could not be made (``AimedThrow.resolve``): the ball stays out of the
    scene. Not a scenario type: what a reactive throw resolves to when no hand position
    keeps the thrower's rules."""

    launch_time_s: float
    aim: Vec3  # what it was to be thrown at: the EE plus the offset at the launch [m, W]
    reason: str

    def position_at(self, t: float) -> np.ndarray:
        return np.array(ABSENT_POSITION)

    def velocity_at(self, t: float) -> np.ndarray:
        return np.zeros(3)

    def threats(self) -> list[Threat]:
        return []


@dc.dataclass
class Thrower:
    """What a person throwing at the robot keeps to; the fields a draw (``ThrowAtRobot``)
    hands on unchanged to the throw it draws (``AimedThrow``): see ``AimedThrow``."""

    lead: bool = True
    min_clearance_m: float = 0.6
    min_path_clearance_m: float = 0.15
    max_aim_raise_m: float = 0.2  # when no direction works, the aim may go up this much [m]
    min_launch_height_m: float = 0.5
    gravity: float = GRAVITY
    end_height_m: float = 0.1

    def validate_thrower(self, where: str) -> None:
        for name in ("min_clearance_m", "min_path_clearance_m", "max_aim_raise_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ScenarioError(f"{where}.{name} = {value}: expected >= 0 [m]")
        _finite(self.min_launch_height_m, f"{where}.min_launch_height_m")
        _positive(self.gravity, f"{where}.gravity")
        _finite(self.end_height_m, f"{where}.end_height_m")
        if self.min_launch_height_m <= self.end_height_m:
            raise ScenarioError(f"{where}.min_launch_height_m = {self.min_launch_height_m}: "
                                f"expected above end_height_m = {self.end_height_m} [m]")

    def thrower(self) -> dict:
        """The Thrower fields, as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dc.fields(Thrower)}


@dc.dataclass
class AimedThrow(Thrower):
    """A ball thrown at the robot *where it is at the launch*, as drawn by ``ThrowAtRobot``.

    A reactive motion: the station resolves it at ``launch_time_s`` with :meth:`resolve`,
    from the robot's true state then, into a ``Ballistic``; until then (and without a
    station, e.g. on the fake ROS robot) the ball is absent. The aim is the EE position
    at launch plus ``offset`` [m, W], plus the EE velocity times the flight time when
    ``lead`` (the thrower leads a moving target). The ball passes the aim after
    ``flight_time_s`` [s] at ``speed`` [m/s], coming from ``approach_yaw_deg`` and
    descending at ``descent_deg``. Two things make a throw one a person can make at the
    arm:

    - the thrower's hand is at least ``min_clearance_m`` off the robot (a person stands
      off it);
    - the ball's centre stays ``min_path_clearance_m`` off the robot until it is within
      twice that of the aim (a ball whose path runs through the base would hit the base
      first: it is not a throw at the arm). The path is checked against the robot as it
      stands at the launch, carried along at the EE's velocity when ``lead``.

    The approach yaw is turned in 30 degree steps until both hold. If no yaw does, the
    aim is raised in steps of ``AIM_RAISE_STEP_M``, up to ``max_aim_raise_m``: a ball
    that must arrive low at that speed and descent has to leave the hand close to the
    robot, and a person standing off it throws higher. If nothing holds, the throw is
    not made (:class:`NoThrow`; the run's ``metrics.json`` lists it in
    ``throws_not_made``).
    """

    launch_time_s: float = 1.0
    offset: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    speed: float = 2.0
    approach_yaw_deg: float = 0.0
    descent_deg: float = 10.0
    flight_time_s: float = 0.5

    def validate(self, where: str) -> None:
        _finite(self.launch_time_s, f"{where}.launch_time_s")
        _vec3(self.offset, f"{where}.offset")
        _positive(self.speed, f"{where}.speed")
        _finite(self.approach_yaw_deg, f"{where}.approach_yaw_deg")
        if not (math.isfinite(self.descent_deg) and -89.0 <= self.descent_deg <= 89.0):
            raise ScenarioError(f"{where}.descent_deg = {self.descent_deg}: expected in "
                                "[-89, 89] [deg]")
        _positive(self.flight_time_s, f"{where}.flight_time_s")
        self.validate_thrower(where)

    def position_at(self, t: float) -> np.ndarray:  # unresolved: not thrown
        return np.array(ABSENT_POSITION)

    def velocity_at(self, t: float) -> np.ndarray:
        return np.zeros(3)

    def resolve(self, t: float, p_WE: np.ndarray, v_WE: np.ndarray,
                clearance: typing.Callable[[np.ndarray], float]) -> Ballistic:
        """The throw made at time ``t`` [s] at the EE at ``p_WE`` moving at ``v_WE`` [m/s];
        ``clearance(p)`` is the distance [m] from a point to the robot."""
        g, T = self.gravity, self.flight_time_s
        gamma = math.radians(self.descent_deg)
        at_ee = np.asarray(p_WE, float) + np.asarray(self.offset, float)
        lead = np.asarray(v_WE, float) if self.lead else np.zeros(3)
        raises = int(math.floor(self.max_aim_raise_m / AIM_RAISE_STEP_M + 1e-9))
        for lift in AIM_RAISE_STEP_M * np.arange(raises + 1):
            for k in range(12):
                v_aim = _approach_velocity(self.speed,
                                           math.radians(self.approach_yaw_deg + 30 * k), gamma)
                flight = T
                for _ in range(3):  # the lead depends on the flight, shortened by the hand
                    aim = at_ee + flight * lead
                    aim[2] = max(aim[2] + lift, self.min_launch_height_m)
                    flight = _flight_from_hand(aim[2], v_aim[2], T, self.min_launch_height_m,
                                               g)
                p0, v0 = _launch(aim, v_aim, flight, g)
                if (clearance(p0) >= self.min_clearance_m
                        and self._path_margin(p0, v0, aim, flight, lead, clearance) >= 0.0):
                    return Ballistic(launch_position=p0.tolist(), launch_velocity=v0.tolist(),
                                     launch_time_s=t, gravity=g, end_height_m=self.end_height_m,
                                     aim=aim.tolist(), aim_time_s=t + flight)
        return NoThrow(launch_time_s=t, aim=at_ee.tolist(), reason=(
            f"no hand {self.min_clearance_m} m off the robot with a path "
            f"{self.min_path_clearance_m} m off it, from any of 12 directions, with the aim "
            f"raised up to {self.max_aim_raise_m} m"))

    def _path_margin(self, p0: np.ndarray, v0: np.ndarray, aim: np.ndarray, flight: float,
                     lead: np.ndarray, clearance: typing.Callable[[np.ndarray], float]
                     ) -> float:
        """Smallest clearance of the ball's path, short of the aim, less the required one
        [m]; the path is sampled every 1/16 of the flight, in the frame of a robot moving at
        ``lead``."""
        c = self.min_path_clearance_m
        if c <= 0.0:
            return 0.0
        worst = math.inf
        for t in np.linspace(0.0, flight, 17)[1:-1]:
            p = p0 + v0 * t - 0.5 * self.gravity * t * t * np.array([0.0, 0.0, 1.0])
            if np.linalg.norm(p - aim) < 2.0 * c:
                break  # the final approach: near the aim the ball is meant to be near the arm
            worst = min(worst, clearance(p - lead * t) - c)
        return worst if worst < math.inf else 0.0

    def threats(self) -> list[Threat]:
        # The window's end is a bound: the ball is down by then from any aim below 2 m.
        vz = self.speed * math.sin(math.radians(self.descent_deg))
        fall = (-vz + math.sqrt(vz * vz + 2 * self.gravity * (2.0 - self.end_height_m))) \
            / self.gravity
        return [Threat("throw", self.launch_time_s,
                       self.launch_time_s + self.flight_time_s + fall, None, self.speed)]


@dc.dataclass
class ThrowAtRobot(Thrower):
    """Balls thrown at the robot from a distance, drawn from the run's seed, realized as
    an ``AimedThrow`` (which the station aims at the robot at the launch).

    The draw: the launch time uniform in ``launch_time_range_s`` [s]; the aim's offset
    from the EE uniform in ``offset`` [m, W] (put it on the hand, the forearm, the
    elbow); the speed at the aim uniform in ``speed_range`` [m/s]; the direction it comes
    from, yaw uniform in ``approach_yaw_deg`` [deg, W]; its descent there uniform in
    ``descent_deg``; the flight time uniform in ``flight_time_range_s`` [s] (the throw's
    length follows: about speed x flight time). ``lead``: aim where the EE will be after
    the flight, at its velocity at launch. The hand stays ``min_clearance_m`` off the
    robot and the ball's path ``min_path_clearance_m`` (see ``AimedThrow``).
    """

    launch_time_range_s: list[float] = dc.field(default_factory=lambda: [1.0, 5.0])
    offset: Region = dc.field(default_factory=lambda: Region([-0.1, -0.1, -0.2],
                                                             [0.1, 0.1, 0.1]))
    speed_range: list[float] = dc.field(default_factory=lambda: [1.5, 2.0])
    approach_yaw_deg: list[float] = dc.field(default_factory=lambda: [0.0, 360.0])
    descent_deg: list[float] = dc.field(default_factory=lambda: [0.0, 20.0])
    flight_time_range_s: list[float] = dc.field(default_factory=lambda: [0.4, 0.6])

    def validate(self, where: str) -> None:
        _interval(self.launch_time_range_s, f"{where}.launch_time_range_s")
        self.offset.validate(f"{where}.offset")
        _interval(self.speed_range, f"{where}.speed_range", 1e-3)
        _interval(self.approach_yaw_deg, f"{where}.approach_yaw_deg")
        _interval(self.descent_deg, f"{where}.descent_deg", -89.0)
        if self.descent_deg[1] > 89.0:
            raise ScenarioError(f"{where}.descent_deg = {self.descent_deg}: expected <= 89")
        _interval(self.flight_time_range_s, f"{where}.flight_time_range_s", 1e-3)
        self.validate_thrower(where)

    def realize(self, rng: np.random.Generator, speed: float | None = None) -> AimedThrow:
        offset = self.offset.sample(rng)
        s = speed if speed is not None else _draw(rng, self.speed_range)
        return AimedThrow(
            launch_time_s=_draw(rng, self.launch_time_range_s), offset=offset.tolist(),
            speed=s, approach_yaw_deg=_draw(rng, self.approach_yaw_deg),
            descent_deg=_draw(rng, self.descent_deg),
            flight_time_s=_draw(rng, self.flight_time_range_s), **self.thrower())


@dc.dataclass
class PoleAttack:
    """One attack with a hand-held pole, drawn from the run's seed: a ``Stab`` or a
    ``Swing`` (uniformly from ``kinds``).

    The draw: an aim point uniform in ``aim`` (put it on a link or the base); the direction
    the person stands in, yaw uniform in ``approach_yaw_deg`` (W; 0: at +x of the aim) and
    elevation in ``approach_pitch_deg`` (> 0: from above); the tip speed uniform in
    ``speed_range`` [m/s]; the start time uniform in ``start_time_range_s``. A stab starts
    ``reach_m`` from the aim, thrusts ``overshoot_m`` through it and goes back; a swing
    pivots about the person's hands ``reach_m`` away (the pole's length), about an axis
    tilted from vertical by an angle uniform in ``swing_tilt_deg`` (oblique swings), and
    the pole is then pulled back ``withdraw_m``.
    """

    kinds: list[str] = dc.field(default_factory=lambda: ["stab", "swing"])
    aim: Region = dc.field(default_factory=Region)
    approach_yaw_deg: list[float] = dc.field(default_factory=lambda: [-45.0, 45.0])
    approach_pitch_deg: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    speed_range: list[float] = dc.field(default_factory=lambda: [1.3, 1.7])
    start_time_range_s: list[float] = dc.field(default_factory=lambda: [1.0, 2.0])
    reach_m: float = 1.0
    overshoot_m: float = 0.1
    hold_s: float = 0.3
    sweep_deg: float = 90.0
    withdraw_m: float = 0.8  # after a swing the pole is pulled back this far [m]
    swing_tilt_deg: list[float] = dc.field(default_factory=lambda: [0.0, 30.0])

    def validate(self, where: str) -> None:
        if not self.kinds or any(k not in ("stab", "swing") for k in self.kinds):
            raise ScenarioError(f"{where}.kinds = {self.kinds}: expected a non-empty list of "
                                "'stab' and 'swing'")
        self.aim.validate(f"{where}.aim")
        _interval(self.approach_yaw_deg, f"{where}.approach_yaw_deg")
        _interval(self.approach_pitch_deg, f"{where}.approach_pitch_deg", -89.0)
        _interval(self.speed_range, f"{where}.speed_range", 1e-3)
        _interval(self.start_time_range_s, f"{where}.start_time_range_s")
        _interval(self.swing_tilt_deg, f"{where}.swing_tilt_deg", -80.0)
        _positive(self.reach_m, f"{where}.reach_m")
        if not (math.isfinite(self.overshoot_m) and self.overshoot_m >= 0):
            raise ScenarioError(f"{where}.overshoot_m = {self.overshoot_m}: expected >= 0 [m]")
        if not (0 < self.sweep_deg < 360):
            raise ScenarioError(f"{where}.sweep_deg = {self.sweep_deg}: expected in (0, 360)")

    @property
    def shaft_length_m(self) -> float:
        """The pole from the tip to the front hand [m], for a stab as for a swing."""
        return self.reach_m

    def realize(self, rng: np.random.Generator, speed: float | None = None) -> Stab | Swing:
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        aim = self.aim.sample(rng)
        yaw = math.radians(_draw(rng, self.approach_yaw_deg))
        pitch = math.radians(_draw(rng, self.approach_pitch_deg))
        s = speed if speed is not None else _draw(rng, self.speed_range)
        start = _draw(rng, self.start_time_range_s)
        tilt = math.radians(_draw(rng, self.swing_tilt_deg))
        towards_person = np.array([math.cos(yaw) * math.cos(pitch),
                                   math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
        hands = aim + self.reach_m * towards_person
        if kind == "stab":
            return Stab(rest=hands.tolist(), aim=aim.tolist(), speed=s, start_time_s=start,
                        overshoot_m=self.overshoot_m, hold_s=self.hold_s,
                        shaft_length_m=self.reach_m)
        side = np.array([-math.sin(yaw), math.cos(yaw), 0.0])  # horizontal, across the approach
        axis = math.cos(tilt) * np.array([0.0, 0.0, 1.0]) + math.sin(tilt) * side
        return Swing(pivot=hands.tolist(), aim=aim.tolist(), axis=axis.tolist(),
                     sweep_deg=self.sweep_deg, speed=s, start_time_s=start,
                     withdraw_m=self.withdraw_m)


Motion = typing.Union[Stationary, Straight, BackAndForth, Waypoints, Ballistic, Stab, Swing,
                      Thrown, Tossed, ThrowAtRobot, AimedThrow, PoleAttack, ShaftEnd]


SPHERE_KINDS = ("airborne", "ground", "pole", "shaft")


def realize_motion(motion, rng: np.random.Generator, speed: float | None = None):
    """The concrete motion of a randomized one (drawn from ``rng``); others as they are."""
    return motion.realize(rng, speed) if hasattr(motion, "realize") else motion


@dc.dataclass
class SphereObstacle:
    """A moving sphere: ``radius`` [m], its motion, and a colour role for the viewer."""

    name: str = "ball"
    radius: float = 0.1
    motion: Motion = dc.field(default_factory=Stationary)
    # "airborne" (red in the paper), "ground" (green), "pole" (a pole's tip) or "shaft" (a
    # pole's shaft: a capsule of this radius from the tip to this marker; ShaftEnd motion)
    kind: str = "airborne"

    def validate(self, where: str) -> None:
        _positive(self.radius, f"{where}.radius")
        if self.kind not in SPHERE_KINDS:
            raise ScenarioError(f"{where}.kind = {self.kind!r}: expected one of {SPHERE_KINDS}")
        if (self.kind == "shaft") != isinstance(self.motion, ShaftEnd):
            raise ScenarioError(f"{where}: kind {self.kind!r} with motion "
                                f"{type(self.motion).__name__}: a ShaftEnd motion goes with "
                                "kind 'shaft' and kind 'shaft' with a ShaftEnd motion")
        self.motion.validate(f"{where}.motion")


def shaft_links(obstacles: typing.Sequence[SphereObstacle]) -> dict[int, int]:
    """{shaft obstacle index: its pole's (tip's) index}; ScenarioError when a ShaftEnd
    names no pole obstacle."""
    index = {o.name: k for k, o in enumerate(obstacles)}
    links = {}
    for k, o in enumerate(obstacles):
        if isinstance(o.motion, ShaftEnd):
            i = index.get(o.motion.pole)
            if i is None or obstacles[i].kind != "pole":
                raise ScenarioError(f"obstacles[{k}].motion.pole = {o.motion.pole!r}: expected "
                                    "the name of an obstacle of kind 'pole'")
            links[k] = i
    return links


def shaft_length(obstacles: typing.Sequence[SphereObstacle], k: int, pole: int) -> float:
    """The length [m] of shaft obstacle k (its ShaftEnd's, or its pole's motion's)."""
    end = obstacles[k].motion
    if end.length_m is not None:
        return float(end.length_m)
    motion = obstacles[pole].motion
    if not hasattr(motion, "shaft_length_m"):
        raise ScenarioError(f"obstacles[{k}].motion.length_m: expected a length [m]; the "
                            f"pole's motion {type(motion).__name__} does not give one")
    return float(motion.shaft_length_m)


@dc.dataclass
class Cylinder:
    """A static vertical cylinder standing on the floor: centre (x, y) [m], radius, height."""

    name: str = "cylinder"
    center_xy: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    radius: float = 0.2
    height: float = 1.0

    def validate(self, where: str) -> None:
        if len(self.center_xy) != 2 or not all(map(math.isfinite, self.center_xy)):
            raise ScenarioError(f"{where}.center_xy = {self.center_xy}: expected [x, y] [m]")
        _positive(self.radius, f"{where}.radius")
        _positive(self.height, f"{where}.height")


@dc.dataclass
class Box:
    """A static box: centre [m], full sizes along its axes [m], yaw about z [rad]."""

    name: str = "box"
    center: Vec3 = dc.field(default_factory=lambda: [0.0, 0.0, 0.5])
    size: Vec3 = dc.field(default_factory=lambda: [1.0, 1.0, 1.0])
    yaw: float = 0.0

    def validate(self, where: str) -> None:
        _vec3(self.center, f"{where}.center")
        for k, s in enumerate(_vec3(self.size, f"{where}.size")):
            _positive(float(s), f"{where}.size[{k}]")


StaticObstacle = typing.Union[Cylinder, Box]
