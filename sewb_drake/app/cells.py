"""Reading the cells of a bench's results.csv and a run's metrics.json."""

import math


def finite_number(x) -> bool:
    """x is a finite number (CSV cells and JSON values: strings, None, floats)."""
    try:
        return x is not None and x != "" and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False
