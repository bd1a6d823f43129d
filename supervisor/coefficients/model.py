"""MISO polynomial steady-state model with named regressors (seed 2, eq. 2).

``y_ss = C0 + sum_{a,b,...} C_{a,b,...} u1^a u2^b ...``: a regressor is a tuple of integer
powers, one per input; ``(0, 0)`` is the constant. A :class:`Structure` names the inputs and
orders the regressors, so coefficient vectors (``H``, ``F`` of eqs. 5–6) and direction vectors
(eq. 11) share one index.

Inputs may be shifted and scaled before the powers are taken (``offsets``, ``scales``): the
model then uses ``z_i = (u_i - offset_i) / scale_i``. Scaling keeps the regressor matrix well
conditioned (an engine speed in rpm cubed would not be). A pure scale does not change the
normalised coefficients ``E = S(H - F)``; an offset does (it mixes the coefficients), so it is
part of the model's definition: centring an input that never comes near zero (an ambient
temperature in K) avoids a regressor that is almost the constant.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bus.errors import UserError

Powers = tuple[int, ...]


def regressor_name(powers: Powers, inputs: Sequence[str]) -> str:
    """Readable name of a regressor: ``"1"``, ``"tps^2"``, ``"tps*rpm"``."""
    parts = []
    for name, p in zip(inputs, powers, strict=True):
        if p == 1:
            parts.append(name)
        elif p > 1:
            parts.append(f"{name}^{p}")
    return "*".join(parts) if parts else "1"


def parse_regressor(text: str, inputs: Sequence[str]) -> Powers:
    """Inverse of :func:`regressor_name` (``"tps^2*rpm"`` -> ``(2, 1)``)."""
    powers = [0] * len(inputs)
    text = text.strip()
    if text == "1":
        return tuple(powers)
    for part in text.split("*"):
        name, _, exp = part.strip().partition("^")
        if name not in inputs:
            raise UserError(f"regressor {text!r}: unknown input {name!r} (inputs: {inputs})")
        try:
            e = int(exp) if exp else 1
        except ValueError:
            raise UserError(f"regressor {text!r}: power {exp!r} is not an integer") from None
        if e < 1:
            raise UserError(f"regressor {text!r}: power must be >= 1")
        powers[list(inputs).index(name)] += e
    return tuple(powers)


@dataclass(frozen=True)
class Structure:
    """Inputs, their scales and the ordered regressors of a model (eq. 2).

    - ``inputs``: input names, e.g. ``("tps", "rpm")``.
    - ``regressors``: tuples of powers, one entry per input; the constant ``(0,)*r`` first
      when present. Duplicates are errors.
    - ``scales``: divide each input by this before taking powers (default 1).
    - ``offsets``: subtract this from each input first (default 0).
    """

    inputs: tuple[str, ...]
    regressors: tuple[Powers, ...]
    scales: tuple[float, ...] = field(default=())
    offsets: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        r = len(self.inputs)
        if r == 0:
            raise UserError("a model needs at least one input")
        if len(set(self.inputs)) != r:
            raise UserError(f"duplicate input names in {self.inputs}")
        if not self.scales:
            object.__setattr__(self, "scales", (1.0,) * r)
        if len(self.scales) != r or any(not (math.isfinite(s) and s > 0) for s in self.scales):
            raise UserError(f"scales must be {r} positive finite numbers, got {self.scales}")
        if not self.offsets:
            object.__setattr__(self, "offsets", (0.0,) * r)
        if len(self.offsets) != r or any(not math.isfinite(o) for o in self.offsets):
            raise UserError(f"offsets must be {r} finite numbers, got {self.offsets}")
        if not self.regressors:
            raise UserError("a model needs at least one regressor")
        for p in self.regressors:
            if len(p) != r or any((not isinstance(e, int)) or e < 0 for e in p):
                raise UserError(f"regressor {p} must be {r} non-negative integer powers")
        if len(set(self.regressors)) != len(self.regressors):
            raise UserError(f"duplicate regressors in {self.regressors}")

    @classmethod
    def from_names(
        cls, inputs: Sequence[str], names: Iterable[str], scales: Sequence[float] = (),
        offsets: Sequence[float] = (),
    ) -> Structure:
        """Build from regressor names such as ``["1", "tps", "tps*rpm"]``."""
        ins = tuple(inputs)
        return cls(ins, tuple(parse_regressor(n, ins) for n in names), tuple(scales),
                   tuple(offsets))

    def normalise(self, u: ArrayLike) -> NDArray[np.float64]:
        """``z = (u - offsets) / scales`` for inputs of shape (n, r) or (r,)."""
        arr = np.atleast_2d(np.asarray(u, dtype=float))
        if arr.shape[1] != len(self.inputs):
            raise UserError(f"expected {len(self.inputs)} inputs per sample, got {arr.shape[1]}")
        return (arr - np.asarray(self.offsets)) / np.asarray(self.scales)

    def with_regressors(self, regressors: Iterable[Powers]) -> Structure:
        return Structure(self.inputs, tuple(regressors), self.scales, self.offsets)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(regressor_name(p, self.inputs) for p in self.regressors)

    def __len__(self) -> int:
        return len(self.regressors)

    def matrix(self, u: ArrayLike) -> NDArray[np.float64]:
        """Regressor matrix Φ (n × X) for inputs ``u`` of shape (n, r) or (r,)."""
        z = self.normalise(u)
        cols = [np.prod(z ** np.asarray(p, dtype=float), axis=1) for p in self.regressors]
        return np.column_stack(cols)


@dataclass(frozen=True)
class PolynomialModel:
    """A structure and its coefficients: ``y_ss(u) = Φ(u) · c`` (eq. 2)."""

    structure: Structure
    coefficients: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.coefficients) != len(self.structure):
            raise UserError(
                f"{len(self.structure)} regressors but {len(self.coefficients)} coefficients"
            )

    @property
    def vector(self) -> NDArray[np.float64]:
        return np.asarray(self.coefficients, dtype=float)

    def predict(self, u: ArrayLike) -> NDArray[np.float64]:
        """Steady-state output for inputs of shape (n, r) or (r,) -> shape (n,)."""
        return self.structure.matrix(u) @ self.vector

    def with_coefficients(self, c: ArrayLike) -> PolynomialModel:
        return PolynomialModel(self.structure, tuple(float(x) for x in np.asarray(c)))


def fit_least_squares(structure: Structure, u: ArrayLike, y: ArrayLike) -> PolynomialModel:
    """Batch least-squares coefficients of ``structure`` from steady points ``(u, y)``."""
    phi = structure.matrix(u)
    yy = np.asarray(y, dtype=float).ravel()
    if phi.shape[0] != yy.size:
        raise UserError(f"{phi.shape[0]} input samples but {yy.size} outputs")
    if phi.shape[0] < phi.shape[1]:
        raise UserError(f"{phi.shape[0]} points cannot fit {phi.shape[1]} coefficients")
    c, *_ = np.linalg.lstsq(phi, yy, rcond=None)
    return PolynomialModel(structure, tuple(float(x) for x in c))
