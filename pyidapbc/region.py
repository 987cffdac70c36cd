"""The admissible region: an axis-aligned box in the plant's state coordinates, on which the
matching condition is imposed, the plant is identified and the certificate is checked."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["Region"]


@dataclass(frozen=True)
class Region:
    """An axis-aligned box ``lo <= x <= hi`` in the plant's state coordinates."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.lo) == len(self.hi)):
            raise ValueError("Region: names, lo and hi must have the same length")
        for n, a, b in zip(self.names, self.lo, self.hi, strict=True):
            if not (np.isfinite(a) and np.isfinite(b) and a < b):
                raise ValueError(f"Region: bounds of {n} must be finite with lo < hi, "
                                 f"got [{a}, {b}]")

    @property
    def lower(self) -> FloatArray:
        return np.array(self.lo, dtype=float)

    @property
    def upper(self) -> FloatArray:
        return np.array(self.hi, dtype=float)

    @property
    def width(self) -> FloatArray:
        return self.upper - self.lower

    def contains(self, X: np.ndarray, strict: bool = False) -> np.ndarray:
        X = np.atleast_2d(X)
        if strict:
            return np.all((X > self.lower) & (X < self.upper), axis=1)
        return np.all((X >= self.lower) & (X <= self.upper), axis=1)

    def sample(self, n: int, seed: int = 0) -> FloatArray:
        """``n`` scrambled Sobol points of the box (deterministic for a seed)."""
        m = max(0, int(np.ceil(np.log2(max(n, 1)))))
        pts = sobol_points(len(self.names), m, seed)[:n]
        return self.lower + pts * self.width

    def boundary_sample(self, n_per_face: int, seed: int = 0) -> FloatArray:
        """Points on the faces of the box (for sublevel sets that must not reach it)."""
        out = []
        for k in range(len(self.names)):
            for side in (self.lower[k], self.upper[k]):
                pts = self.sample(n_per_face, seed + 2 * k + (side == self.upper[k]))
                pts[:, k] = side
                out.append(pts)
        return np.vstack(out)

    def to_dict(self) -> dict[str, list[float]]:
        return {n: [float(a), float(b)] for n, a, b in zip(self.names, self.lo, self.hi,
                                                            strict=True)}

    @classmethod
    def around(cls, names: Sequence[str], x_star: np.ndarray, x0: np.ndarray,
               domain: Mapping[str, tuple[float, float]] | None = None,
               given: Mapping[str, tuple[float, float]] | None = None) -> Region:
        """The study's region: ``given`` bounds where stated, else a box around ``x*`` and
        ``x0`` (1.5 times their spread, at least a quarter of their magnitude, at least
        0.1), clipped to the admissible ``domain``."""
        lo, hi = [], []
        for i, name in enumerate(names):
            if given and name in given:
                a, b = given[name]
            else:
                c = 0.5 * (x_star[i] + x0[i])
                half = max(1.5 * abs(x0[i] - x_star[i]),
                           0.25 * max(abs(x_star[i]), abs(x0[i])), 0.1)
                a, b = c - half, c + half
                if domain and name in domain:
                    d_lo, d_hi = domain[name]
                    a, b = max(a, d_lo), min(b, d_hi)
            lo.append(float(a))
            hi.append(float(b))
        return cls(tuple(names), tuple(lo), tuple(hi))


def sobol_points(d: int, m: int, seed: int) -> FloatArray:
    """``2^m`` scrambled Sobol points of the unit cube in ``d`` dimensions
    (``scipy.stats.qmc.Sobol``), kept in the cache folder per scipy version: importing
    ``scipy.stats`` parses every distribution's docstring (0.5 s of each study's start-up);
    a cached file is read instead (``numpy.load`` without pickles)."""
    import scipy

    from .env import cache_dir

    path = cache_dir() / "sobol" / f"sobol-{scipy.__version__}-{d}-{m}-{seed}.npy"
    try:
        pts = np.load(path, allow_pickle=False)
        if pts.shape == (2 ** m, d) and pts.dtype == np.float64:
            return pts
    except (OSError, ValueError):
        pass
    from scipy.stats import qmc

    pts = qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            np.save(fh, pts, allow_pickle=False)
        os.replace(tmp, path)  # atomic: parallel processes may race here
    except OSError:
        pass  # a read-only cache: computed again next time
    return pts

