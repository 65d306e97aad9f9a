"""``!Clutter``: static obstacles drawn from the scenario's seed (a ``static_obstacles`` entry).

The drawn boxes and cylinders replace the entry when the scenario is realized
(:func:`draw_clutter`, called by ``realize_scenario``), so the run folder's
``scenario.yaml`` holds the scene as it was drawn and runs again as it is.

Units: m, rad. Frame: W (z up, the floor z = 0).
"""

import dataclasses as dc
import math

import numpy as np

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.obstacles import Box, Cylinder

ATTEMPTS_PER_OBSTACLE = 200  # draws tried for each obstacle before the scene is refused


@dc.dataclass
class Clutter:
    """``count`` obstacles, each a box (share ``box_fraction``, turned by a yaw drawn in
    [0, pi)) or an upright cylinder, placed uniformly in the area. Sizes: a cylinder's
    diameter and a box's two sides are drawn from ``size_range_m``, the height from
    ``height_range_m``. Any two are ``min_gap_m`` apart or more (between their bounding
    circles), and each keeps ``keep_out_m`` from the start area's centre and from every EE
    target's (x, y) (its bounding circle's edge)."""

    name: str = "clutter"
    count: int = 12
    x_range: list[float] = dc.field(default_factory=lambda: [0.8, 4.5])  # [m]
    y_range: list[float] = dc.field(default_factory=lambda: [-2.0, 2.0])  # [m]
    size_range_m: list[float] = dc.field(default_factory=lambda: [0.3, 0.7])  # [m]
    height_range_m: list[float] = dc.field(default_factory=lambda: [0.6, 1.2])  # [m]
    box_fraction: float = 0.5
    min_gap_m: float = 0.2  # [m]
    keep_out_m: float = 0.8  # [m]

    def validate(self, where: str) -> None:
        def check(ok: bool, field: str, expected: str) -> None:
            if not ok:
                raise ScenarioError(f"{where}.{field} = {getattr(self, field)!r}: expected "
                                    f"{expected}")

        def interval(field: str, low: float) -> None:
            v = getattr(self, field)
            check(len(v) == 2 and all(isinstance(x, (int, float)) and math.isfinite(x)
                                      for x in v) and low <= v[0] <= v[1],
                  field, f"[low, high] with {low} <= low <= high [m]")

        check(isinstance(self.count, int) and self.count >= 0, "count", "an integer >= 0")
        interval("x_range", -math.inf)
        interval("y_range", -math.inf)
        interval("size_range_m", 1e-3)
        interval("height_range_m", 1e-3)
        check(0.0 <= self.box_fraction <= 1.0, "box_fraction", "in [0, 1]")
        check(math.isfinite(self.min_gap_m) and self.min_gap_m >= 0, "min_gap_m", ">= 0 [m]")
        check(math.isfinite(self.keep_out_m) and self.keep_out_m >= 0, "keep_out_m",
              ">= 0 [m]")


def draw_clutter(clutter: Clutter, rng: np.random.Generator, keep_clear: np.ndarray,
                 where: str) -> list:
    """The obstacles of ``clutter``, drawn with ``rng``; ``keep_clear`` (K, 2) the points
    they keep ``keep_out_m`` from [m]. Raises ScenarioError naming ``where`` when they do
    not fit the area."""
    placed: list[tuple[float, float, float]] = []  # (x, y, bounding radius)
    out: list = []
    for i in range(clutter.count):
        for _ in range(ATTEMPTS_PER_OBSTACLE):
            is_box = bool(rng.random() < clutter.box_fraction)
            sx, sy = (float(rng.uniform(*clutter.size_range_m)) for _ in range(2))
            height = float(rng.uniform(*clutter.height_range_m))
            yaw = float(rng.uniform(0.0, math.pi))
            x, y = float(rng.uniform(*clutter.x_range)), float(rng.uniform(*clutter.y_range))
            r = 0.5 * math.hypot(sx, sy) if is_box else 0.5 * sx
            if any(math.hypot(x - px, y - py) < r + pr + clutter.min_gap_m
                   for px, py, pr in placed):
                continue
            if len(keep_clear) and np.min(np.hypot(keep_clear[:, 0] - x,
                                                   keep_clear[:, 1] - y)) < r + clutter.keep_out_m:
                continue
            break
        else:
            raise ScenarioError(
                f"{where}: obstacle {i + 1} of count = {clutter.count} does not fit "
                f"x_range {clutter.x_range}, y_range {clutter.y_range} with min_gap_m = "
                f"{clutter.min_gap_m} and keep_out_m = {clutter.keep_out_m} after "
                f"{ATTEMPTS_PER_OBSTACLE} draws: expected fewer or smaller obstacles, or a "
                "larger area")
        placed.append((x, y, r))
        name = f"{clutter.name}_{i}"
        out.append(Box(name=name, center=[x, y, 0.5 * height], size=[sx, sy, height], yaw=yaw)
                   if is_box else Cylinder(name=name, center_xy=[x, y], radius=0.5 * sx,
                                           height=height))
    return out
