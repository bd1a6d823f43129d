"""Small breakpoint tables interpolated with plain Python (the lane's step is on the hot path).

A :class:`Table` holds strictly increasing breakpoints ``x`` and values ``y``; ``table(x)``
interpolates linearly and holds the end values outside the breakpoints (a schedule is never
extrapolated past what was designed).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from itertools import pairwise


class Table:
    """Piecewise-linear ``y(x)`` with flat ends; construction validates, evaluation is cheap."""

    __slots__ = ("_n", "_slope", "_x", "_y")

    def __init__(self, x: Sequence[float], y: Sequence[float]) -> None:
        if len(x) != len(y):
            raise ValueError(f"table: {len(x)} breakpoints but {len(y)} values")
        if len(x) < 2:
            raise ValueError("table: at least 2 breakpoints are needed")
        for a, b in pairwise(x):
            if not b > a:
                raise ValueError(f"table: breakpoints must strictly increase ({a} then {b})")
        self._x = tuple(float(v) for v in x)
        self._y = tuple(float(v) for v in y)
        self._n = len(self._x)
        self._slope = tuple(
            (self._y[i + 1] - self._y[i]) / (self._x[i + 1] - self._x[i])
            for i in range(self._n - 1)
        )

    @property
    def x(self) -> tuple[float, ...]:
        return self._x

    @property
    def y(self) -> tuple[float, ...]:
        return self._y

    def at(self, x: float) -> float:
        """``y(x)``; also ``table(x)``. (A method call costs less than an instance call.)"""
        i = bisect_right(self._x, x)
        if i <= 0:
            return self._y[0]
        if i >= self._n:
            return self._y[-1]
        i -= 1
        return self._y[i] + self._slope[i] * (x - self._x[i])

    __call__ = at

    def scaled(self, factor: float) -> Table:
        """The same breakpoints with every value multiplied by ``factor``."""
        return Table(self._x, [v * factor for v in self._y])

    def floored(self, floor: float) -> Table:
        """The same breakpoints with every value at least ``floor``."""
        return Table(self._x, [max(v, floor) for v in self._y])
