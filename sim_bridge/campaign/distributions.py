"""The distributions of a campaign file: uniform, normal, log-normal, choice, or a constant.

Each is read from one TOML value of a campaign's ``[plant]``, ``[belief]`` or
``[scenario]`` table (:mod:`.spec`)::

    0.43                                                     # a constant
    { dist = "uniform", low = 0.35, high = 0.55 }
    { dist = "normal", mean = 0.43, std = 0.03, bounds = [0.3, 0.6] }
    { dist = "lognormal", median = 0.3, sigma = 0.4, bounds = [0.05, 1.5] }
    { dist = "choice", values = [1.68, 1.70, 1.72], weights = [1, 2, 1] }

Numbers may be lists of one length (``mean = [0, 0, 0], std = [0.5, 0.5, 0.1]``): a
vector of independent components, for a vector key such as ``world.wind.mean``; a
number next to a list is used for every component. ``bounds`` truncate a normal or
log-normal (``-inf``/``inf`` leave a side open); the draw is the truncated
distribution's inverse CDF at a uniform number, so every draw is inside them and costs
one uniform number per component, whatever the bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from twinlift.tables import Table

__all__ = ["KINDS", "Distribution", "read_distribution"]

KINDS = ("uniform", "normal", "lognormal", "choice")
#: Where an unbounded normal or log-normal is checked against the key's range (sigmas).
TAIL_SIGMAS = 6.0
_TINY = 1e-12

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Distribution:
    """One parameter's distribution (``kind``: ``constant`` or one of :data:`KINDS`).

    ``size`` is ``None`` for a scalar, else the number of independent components.
    """

    kind: str
    size: int | None = None
    value: Any = None  #: constant
    a: Array | None = None  #: uniform low, normal mean, lognormal ln(median)
    b: Array | None = None  #: uniform high, normal std, lognormal sigma
    lo: Array | None = None  #: truncation (normal: x, lognormal: ln x)
    hi: Array | None = None
    values: tuple[Any, ...] = ()  #: choice
    weights: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> Any:
        """One draw: a number, a list of ``size`` numbers, or a choice's value."""
        if self.kind == "constant":
            return self.value
        if self.kind == "choice":
            cum = np.cumsum(self.weights)
            i = int(np.searchsorted(cum, rng.random() * cum[-1], side="right"))
            return self.values[min(i, len(self.values) - 1)]
        assert self.a is not None and self.b is not None
        u = np.clip(rng.random(self.size or 1), _TINY, 1.0 - _TINY)
        x = self.quantile(u)
        return float(x[0]) if self.size is None else [float(v) for v in x]

    def quantile(self, u: Array) -> Array:
        """The inverse CDF at ``u`` (one per component), within the bounds."""
        assert self.a is not None and self.b is not None
        if self.kind == "uniform":
            out: Array = self.a + u * (self.b - self.a)
            return out
        assert self.lo is not None and self.hi is not None
        fa = ndtr((self.lo - self.a) / self.b)
        fb = ndtr((self.hi - self.a) / self.b)
        z = self.a + self.b * ndtri(fa + u * (fb - fa))
        # (the truncated tails' round-off must not step outside the bounds)
        z = np.clip(z, self.lo, self.hi)
        return np.exp(z) if self.kind == "lognormal" else np.asarray(z, dtype=float)

    def extremes(self) -> list[Any]:
        """The values at the ends of the support (6 sigma for an open side): what to check."""
        if self.kind == "constant":
            return [self.value]
        if self.kind == "choice":
            return list(self.values)
        assert self.a is not None and self.b is not None
        if self.kind == "uniform":
            ends = [np.atleast_1d(self.a), np.atleast_1d(self.b)]
        else:
            p = math.erfc(TAIL_SIGMAS / math.sqrt(2.0)) / 2.0
            n = self.size or 1
            ends = [np.atleast_1d(self.quantile(np.full(n, u))) for u in (p, 1.0 - p)]
        return [float(x[0]) if self.size is None else [float(v) for v in x] for x in ends]

    def describe(self) -> str:
        """Short text for messages and the summary (``normal(0.43, 0.03) in [0.3, 0.6]``)."""

        def num(x: Array | None, f: Any = None) -> str:
            assert x is not None
            vals = [f(v) if f else v for v in np.atleast_1d(x).tolist()]
            text = [f"{v:g}" for v in vals]
            return text[0] if self.size is None else "[" + ", ".join(text) + "]"

        if self.kind == "constant":
            return f"constant {self.value!r}"
        if self.kind == "choice":
            return f"choice of {len(self.values)}"
        if self.kind == "uniform":
            return f"uniform({num(self.a)}, {num(self.b)})"
        exp = math.exp if self.kind == "lognormal" else None
        head = (
            f"normal({num(self.a)}, {num(self.b)})"
            if self.kind == "normal"
            else f"lognormal(median {num(self.a, math.exp)}, sigma {num(self.b)})"
        )
        assert self.lo is not None and self.hi is not None
        if np.all(np.isinf(self.lo)) and np.all(np.isinf(self.hi)):
            return head
        return f"{head} in [{num(self.lo, exp)}, {num(self.hi, exp)}]"


def _numbers(t: Table, name: str) -> Array:
    """Required: a number or a list of numbers (``inf`` allowed), as an array (0-d: a number)."""
    v = t.get(name)
    if isinstance(v, list):
        if not v:
            raise t.error(name, "must be a number or a non-empty list of numbers")
        for i, x in enumerate(v):
            if not isinstance(x, int | float) or isinstance(x, bool) or math.isnan(x):
                raise t.error(f"{name}[{i}]", f"must be a number, got {x!r}")
        return np.asarray(v, dtype=float)
    if not isinstance(v, int | float) or isinstance(v, bool) or math.isnan(v):
        raise t.error(name, f"must be a number or a list of numbers, got {v!r}")
    return np.asarray(float(v))


def _finite(t: Table, name: str, x: Array) -> None:
    if not np.all(np.isfinite(x)):
        raise t.error(name, f"must be finite, got {x.tolist()!r}")


def _size(t: Table, arrays: dict[str, Array]) -> int | None:
    sizes = {k: a.size for k, a in arrays.items() if a.ndim == 1}
    if len(set(sizes.values())) > 1:
        listed = ", ".join(f"{k} has {n}" for k, n in sizes.items())
        raise t.error("", f"lists of different lengths ({listed})")
    return next(iter(sizes.values()), None)


def _bounds(t: Table, n: int | None, log: bool) -> tuple[Array, Array]:
    v = t.get("bounds", [-math.inf, math.inf])
    if not isinstance(v, list) or len(v) != 2:
        raise t.error("bounds", f"must be [low, high], got {v!r}")
    sub = Table({"low": v[0], "high": v[1]}, t.dotted("bounds"), t.source, error=t.error_type)
    lo, hi = _numbers(sub, "low"), _numbers(sub, "high")
    shape = (n,) if n is not None else ()
    for side, x in (("low", lo), ("high", hi)):
        if x.ndim == 1 and x.size != (n or 0):
            raise t.error("bounds", f"{side} must be a number or a list of {n or 1}")
    lo, hi = np.broadcast_to(lo, shape).astype(float), np.broadcast_to(hi, shape).astype(float)
    if np.any(lo >= hi):
        raise t.error("bounds", f"low must be below high, got {lo.tolist()} and {hi.tolist()}")
    if log:
        if np.any(hi <= 0.0):
            raise t.error("bounds", "a log-normal's upper bound must be positive")
        with np.errstate(divide="ignore"):
            lo = np.where(lo <= 0.0, -math.inf, np.log(np.maximum(lo, 1e-300)))
        hi = np.log(hi)
    return lo, hi


def read_distribution(t: Table, name: str) -> Distribution:
    """The distribution of key ``name`` of table ``t`` (a constant unless a ``dist`` table)."""
    raw = t.get(name)
    if not isinstance(raw, dict):
        return Distribution("constant", value=raw)
    d = t.table(name)
    if not d.has("dist"):
        raise d.error(
            "dist",
            f"missing: a distribution needs dist = {' | '.join(KINDS)} (a plain value is a "
            "constant)",
        )
    kind = d.choice("dist", None, KINDS)
    if kind == "choice":
        values = d.get("values")
        if not isinstance(values, list) or not values:
            raise d.error("values", f"must be a non-empty list, got {values!r}")
        if len({type(v) for v in values}) > 1:
            raise d.error("values", "must all be of one type")
        w = d.get("weights", [1.0] * len(values))
        if not isinstance(w, list) or len(w) != len(values):
            raise d.error("weights", f"must be a list of {len(values)} numbers")
        for i, x in enumerate(w):
            if isinstance(x, bool) or not isinstance(x, int | float) or not x >= 0.0:
                raise d.error(f"weights[{i}]", f"must be a number >= 0, got {x!r}")
        if sum(w) <= 0.0:
            raise d.error("weights", "must not all be zero")
        d.done()
        return Distribution(kind, values=tuple(values), weights=tuple(float(x) for x in w))
    if kind == "uniform":
        a, b = _numbers(d, "low"), _numbers(d, "high")
        _finite(d, "low", a)
        _finite(d, "high", b)
        n = _size(d, {"low": a, "high": b})
        a, b = _broadcast(a, b, n)
        if np.any(a >= b):
            raise d.error("high", f"must be above low, got low {a.tolist()} and high {b.tolist()}")
        d.done()
        return Distribution(kind, n, a=a, b=b)
    if kind == "normal":
        a, b = _numbers(d, "mean"), _numbers(d, "std")
        names = ("mean", "std")
    else:
        a, b = _numbers(d, "median"), _numbers(d, "sigma")
        names = ("median", "sigma")
    _finite(d, names[0], a)
    _finite(d, names[1], b)
    if np.any(b <= 0.0):
        raise d.error(names[1], f"must be positive, got {b.tolist()}")
    if kind == "lognormal":
        if np.any(a <= 0.0):
            raise d.error("median", f"must be positive, got {a.tolist()}")
        a = np.log(a)
    n = _size(d, {names[0]: a, names[1]: b})
    a, b = _broadcast(a, b, n)
    lo, hi = _bounds(d, n, kind == "lognormal")
    if np.any(ndtr((hi - a) / b) - ndtr((lo - a) / b) < 1e-9):
        raise d.error("bounds", "leave (almost) nothing of the distribution between them")
    d.done()
    return Distribution(kind, n, a=a, b=b, lo=lo, hi=hi)


def _broadcast(a: Array, b: Array, n: int | None) -> tuple[Array, Array]:
    shape = (n,) if n is not None else ()
    return np.broadcast_to(a, shape).astype(float), np.broadcast_to(b, shape).astype(float)
