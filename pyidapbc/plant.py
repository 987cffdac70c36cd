"""The plant ``x' = f(x) + g(x) u`` [pH_affine]: numbers from the FMU, symbols from Modelica.

``f`` and ``g`` are evaluated through the FMU's Model Exchange interface (``g`` from
``fmi2GetDirectionalDerivative`` with respect to the inputs); the symbolic twin comes from the
same Modelica source, so the plant's equations are never retyped
(:meth:`Plant.from_modelica`), or, for an FMU without source, is identified from the FMU's
``f`` and ``g`` by sparse regression (:meth:`Plant.from_fmu`, :mod:`pyidapbc.identify`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp

from .errors import UserError
from .fmu.frontend import SymbolicModel, load_model
from .fmu.instance import ModelExchangeInstance
from .identify import IdentifiedModel

if TYPE_CHECKING:
    from .dictionary import Library
    from .region import Region


class Plant:
    """A control-affine FMU plant with its symbolic twin.

    ``model`` is the Modelica source (a path), a :class:`SymbolicModel` built from it, or an
    :class:`~pyidapbc.identify.IdentifiedModel` (see :meth:`from_fmu`).
    """

    def __init__(self, fmu: str | Path, model: str | Path | SymbolicModel,
                 parameters: dict[str, float] | None = None, check: bool = True) -> None:
        self.fmu = Path(fmu)
        self.symbolic = model if isinstance(model, SymbolicModel) else load_model(model)
        unknown = sorted(set(parameters or {}) - {v.name for v in self.symbolic.parameters})
        if unknown:
            raise UserError(f"{self.symbolic.source}: model {self.symbolic.name} has no "
                            f"parameter {unknown[0]!r}")
        self.parameters = self.symbolic.parameter_values | {
            k: float(v) for k, v in (parameters or {}).items()}
        if isinstance(self.symbolic, IdentifiedModel):
            self._check_identified(self.symbolic)
        self.instance = ModelExchangeInstance(self.fmu, parameters)
        self.description = self.instance.description
        self.state_names = list(self.instance.state_names)
        self.input_names = list(self.instance.input_names)
        if (self.state_names != self.symbolic.state_names
                or self.input_names != self.symbolic.input_names):
            raise UserError(f"{self.fmu}: states/inputs {self.state_names}/{self.input_names} do "
                            f"not match {self.symbolic.source} "
                            f"({self.symbolic.state_names}/{self.symbolic.input_names})")
        self.n, self.m = len(self.state_names), len(self.input_names)
        if check:
            try:
                self.check(self._check_points())
            except BaseException:
                self.instance.close()  # a refused plant leaves no FMU instance behind
                raise

    @classmethod
    def from_fmu(cls, fmu: str | Path, region: Region | Mapping[str, Sequence[float]],
                 library: Library | None = None, parameters: dict[str, float] | None = None,
                 *, samples: int = 512, validation_samples: int = 1024,
                 tolerance: float = 1e-9, seed: int = 0) -> Plant:
        """A plant given only as an FMU: the symbolic twin is identified from the FMU's
        ``f`` and ``g`` on ``region`` in ``library`` (default: monomials of degree <= 3) with
        the FMU's parameters fixed at their values (``parameters`` overriding the defaults),
        by :func:`pyidapbc.identify.identify` (Sobol ``samples``, validation on
        ``validation_samples`` fresh ones to relative ``tolerance``); a plant that cannot be
        identified to the tolerance is a one-line UserError."""
        from .identify import identify

        twin = identify(fmu, region, library, parameters, samples=samples,
                        validation_samples=validation_samples, tolerance=tolerance, seed=seed)
        return cls(fmu, twin, parameters, check=False)  # validated on fresh samples already

    @classmethod
    def from_modelica(cls, model_mo: str | Path, fmu: str | Path | None = None,
                      parameters: dict[str, float] | None = None,
                      out_dir: str | Path | None = None, check: bool = True) -> Plant:
        """A plant from its Modelica source; without ``fmu`` the FMU is built from it (into
        ``out_dir``, default ``$PYIDAPBC_CACHE/plants/<hash of the source>/``)."""
        if fmu is not None:
            return cls(fmu, model_mo, parameters, check)
        import hashlib

        from .env import cache_dir
        from .fmu.build import build_model
        from .native import compiler

        compiler()  # fail early, before the symbolic work
        path = Path(model_mo)
        symbolic = load_model(path)
        if out_dir is None:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
            out_dir = cache_dir() / "plants" / digest
        built = build_model(symbolic, out_dir).fmu
        return cls(built, symbolic, parameters, check)

    def __reduce__(self) -> tuple[object, ...]:
        """Pickled as its construction (a worker process opens its own FMU instance); an
        identified twin travels with its expressions (no identification in the worker)."""
        model = self.symbolic if isinstance(self.symbolic, IdentifiedModel) \
            else self.symbolic.source
        return (type(self), (self.fmu, model, dict(self.parameters), False))

    @property
    def identified(self) -> bool:
        """Whether the symbolic twin was identified from the FMU (no Modelica source)."""
        return isinstance(self.symbolic, IdentifiedModel)

    def _check_identified(self, twin: IdentifiedModel) -> None:
        """The FMU and parameters must be those the twin was identified from."""
        from .fmu.description import read_description

        report = twin.report
        if report is None:
            return
        if read_description(self.fmu).sha256 != report.sha256:
            raise UserError(f"{self.fmu}: not the FMU the symbolic twin was identified from "
                            f"({report.fmu}, changed since?): identify again")
        changed = sorted(k for k, v in self.parameters.items()
                         if k in report.parameters and v != report.parameters[k])
        if changed:
            k = changed[0]
            raise UserError(f"{self.fmu}: parameter {k} = {self.parameters[k]:g} differs from "
                            f"the value the symbolic twin was identified at "
                            f"({report.parameters[k]:g}): identify again with these parameters")

    def _check_points(self) -> np.ndarray:
        """Where :meth:`check` compares the FMU with the twin: the identification region for
        an identified twin, a fixed box of positive states otherwise."""
        twin = self.symbolic
        if isinstance(twin, IdentifiedModel) and twin.report is not None:
            from .region import Region

            r = twin.report.region
            names = tuple(self.state_names)
            return Region(names, tuple(r[k][0] for k in names),
                          tuple(r[k][1] for k in names)).sample(8, seed=12345)
        return np.random.default_rng(0).uniform(0.1, 1.0, size=(8, self.n))

    # -- numbers through the FMU ------------------------------------------------------------
    def F(self, X: np.ndarray, U: np.ndarray, t: float = 0.0) -> np.ndarray:
        """``der(x)`` for a batch of states ``(N, n)`` and inputs ``(N, m)``."""
        X, U = np.atleast_2d(X), np.atleast_2d(U)
        return np.array([self.instance.derivatives(x, u, t) for x, u in zip(X, U, strict=True)])

    def f_g(self, X: np.ndarray, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Drift ``f(x) = F(x, 0)`` ``(N, n)`` and input matrix ``g(x) = dF/du`` ``(N, n, m)``."""
        X = np.atleast_2d(X)
        zero = np.zeros(self.m)
        f = np.empty((len(X), self.n))
        g = np.empty((len(X), self.n, self.m))
        for i, x in enumerate(X):
            self.instance.derivatives(x, zero, t, out=f[i])
            g[i] = self.instance.input_jacobian()
        return f, g

    def f(self, X: np.ndarray) -> np.ndarray:
        return self.f_g(X)[0]

    def g(self, X: np.ndarray) -> np.ndarray:
        return self.f_g(X)[1]

    def _check_finite(self, F_sym: list) -> None:
        """UserError if the parameters make ``der(x)`` infinite or undefined (a zero mass)."""
        bad = (sp.zoo, sp.nan, sp.oo, -sp.oo)
        for i, e in enumerate(F_sym):
            if any(e.has(b) for b in bad):
                raw = self.symbolic.rhs()[i].free_symbols
                zeros = sorted(p.name for p in self.symbolic.parameters
                               if p.symbol in raw and self.parameters.get(p.name) == 0.0)
                used = sorted((p.name, self.parameters[p.name]) for p in self.symbolic.parameters
                              if p.symbol in raw and p.name in self.parameters)
                why = (f" (parameter {', '.join(f'{z} = 0' for z in zeros)})" if zeros else
                       f" (parameters {', '.join(f'{k} = {v:g}' for k, v in used)})" if used
                       else "")
                raise UserError(f"{self.symbolic.source}: der({self.state_names[i]}) is not "
                                f"finite with these parameters: a division by zero{why}")

    def check(self, X: np.ndarray, tol: float = 1e-8) -> None:
        """Raise UserError unless the FMU is control-affine at ``X`` and agrees with the source."""
        F_sym = self.symbolic.substitute_parameters(self.symbolic.rhs(), self.parameters)
        self._check_finite(F_sym)  # before the FMU divides by a zero mass
        f, g = self.f_g(X)
        rng = np.random.default_rng(1)
        for u in (rng.normal(size=self.m), 10 * rng.normal(size=self.m)):
            F = self.F(X, np.tile(u, (len(X), 1)))
            err = np.max(np.abs(F - f - g @ u)) / max(1.0, float(np.max(np.abs(F))))
            if err > tol:
                raise UserError(f"{self.fmu}: plant is not control-affine in "
                                f"{self.input_names} (deviation {err:.2g} > {tol:g})")
        fn = sp.lambdify([list(self.symbolic.x), list(self.symbolic.u)], list(F_sym), "numpy")
        u = rng.normal(size=self.m)
        num = self.F(X, np.tile(u, (len(X), 1)))
        sym = np.array([np.asarray(fn(x, u), dtype=float) for x in X])
        err = np.max(np.abs(num - sym)) / max(1.0, float(np.max(np.abs(sym))))
        if err > tol:
            raise UserError(f"{self.fmu} disagrees with {self.symbolic.source} (relative "
                            f"difference {err:.2g}): rebuild the FMU from the Modelica source")

    # -- g^+ and g_perp [matchingconditions, statefeedback] -----------------------------------
    @staticmethod
    def g_plus(g: np.ndarray) -> np.ndarray:
        """Left pseudo-inverse ``g^+ = (g' g)^-1 g'`` for a batch ``(N, n, m)`` -> ``(N, m, n)``."""
        return np.linalg.pinv(g)

    @staticmethod
    def g_perp(g: np.ndarray) -> np.ndarray:
        """Full-rank left annihilator ``g_perp g = 0``, orthonormal rows, ``(N, n - m, n)``."""
        u, s, _ = np.linalg.svd(g, full_matrices=True)
        m = g.shape[-1]
        return np.swapaxes(u[..., :, m:], -1, -2)

    # -- symbols -------------------------------------------------------------------------------
    def symbolic_f_g(self, numeric: bool = True) -> tuple[sp.Matrix, sp.Matrix]:
        """``f(x)`` and ``g(x)`` in sympy, parameters substituted unless ``numeric=False``."""
        f, g = self.symbolic.control_affine()
        if numeric:
            f = self.symbolic.substitute_parameters(f, self.parameters)
            g = self.symbolic.substitute_parameters(g, self.parameters)
        return f, g

    def symbolic_g_perp(self, numeric: bool = True) -> sp.Matrix:
        """A full-rank left annihilator of ``g(x)`` in sympy (rows span the left null space)."""
        _, g = self.symbolic_f_g(numeric)
        rows = g.T.nullspace()
        return sp.Matrix.vstack(*[r.T for r in rows])

    def close(self) -> None:
        self.instance.close()

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
