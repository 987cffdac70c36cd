"""The closed-loop kernel's specialized build (compile-time shape, monomial recipe and J_d/R_d
entries) against the generic build on the same problem: the same bits, for the state, the
outputs, the sensitivities and the Jacobian; a problem it was not built for is refused; the
macro prelude of a build takes C identifiers and integers only."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

from pyidapbc import native
from pyidapbc.closed_loop import ClosedLoop, SimulationOptions
from pyidapbc.closed_loop.kernel import _kernel
from pyidapbc.dictionary import PolynomialLibrary
from pyidapbc.plant import Plant
from pyidapbc.target import TargetStructure, TargetSystem

ROOT = Path(__file__).resolve().parents[1]
OPTIONS = SimulationOptions(rtol=1e-8, atol=1e-10)


def _design(plant: Plant, structure: TargetStructure, density: float, seed: int) -> TargetSystem:
    """Every coefficient random (small), a fraction ``density`` of them active, and a quadratic
    H_d bowl so that the run stays bounded."""
    lib = PolynomialLibrary(plant.state_names, degree=4)
    target = TargetSystem(structure, lib)
    rng = np.random.default_rng(seed)
    theta = 0.05 * rng.normal(size=target.n_params)
    names = target.param_names
    for s in plant.state_names:
        theta[names.index(f"H_d[{s}^2]")] = 1.0
    target.theta = theta
    masks = rng.random(target.n_params) < density
    masks[[names.index(f"H_d[{s}^2]") for s in plant.state_names]] = True
    target.masks = masks
    return target


def _runs(loop: ClosedLoop, x0: np.ndarray) -> dict[str, np.ndarray]:
    """State run, sensitivity run (coefficients and x0) and Jacobian: every kernel entry."""
    out = {}
    r = loop.simulate(x0, 1.0, n_output=51)
    out.update(x=r.x, u=r.u, eta=r.eta, counts=np.array([r.n_rhs, r.n_steps]))
    active = np.flatnonzero(loop.target.masks)[:6]
    r = loop.simulate(x0, 1.0, n_output=51,
                      sensitivities=[*map(int, active), -1, -loop.plant.n])
    out.update(sx=r.x, S=r.S, dU=r.dU, dEta=r.dEta)
    A, u = loop.jacobian(x0)
    out.update(A=A, ju=u)
    return out


@pytest.mark.parametrize("name", ["Microactuator", "MassSpringDamper", "InertiaWheelPendulum"])
@pytest.mark.parametrize("structure, density", [
    ("default", 1.0), ("default", 0.3), ("full_psd", 0.5), ("diagonal", 0.6)])
@pytest.mark.parametrize("varying_g", [False, True])
def test_specialized_build_gives_the_generic_builds_bits(name, structure, density, varying_g):
    with Plant(ROOT / "fmus" / f"{name}.fmu", ROOT / "models" / f"{name}.mo") as plant:
        kind = {"default": TargetStructure(plant.n),
                "full_psd": TargetStructure(plant.n, "full", psd=True),
                "diagonal": TargetStructure(plant.n, "diagonal")}[structure]
        loop = ClosedLoop(plant, _design(plant, kind, density, seed=plant.n), OPTIONS)
        assert loop._lib is not _kernel(), "the loop runs the specialized build"
        if varying_g:  # the general path: g read at every rhs, dg/dx by differences
            loop._problem.affine_g = loop._problem.g_const = 0
        x0 = np.full(plant.n, 0.1)
        special = _runs(loop, x0)
        loop._lib = _kernel()  # the generic build, the same problem
        generic = _runs(loop, x0)
    assert special["counts"][0] > 50
    for key, value in generic.items():
        np.testing.assert_array_equal(special[key], value, err_msg=key)


def test_specialized_build_refuses_another_problem(plant):
    """A build for one shape, recipe and entries returns BAD_PROBLEM (status "bad_problem")
    for a problem with another of them; the run's outputs stay NaN."""
    target = _design(plant, TargetStructure(3), 1.0, seed=1)
    loop = ClosedLoop(plant, target, OPTIONS)
    p = loop._problem
    x0 = np.array([0.2, 0.0, 0.6])
    assert loop.simulate(x0, 0.1).ok
    for field, value in (("nJ", p.nJ - 1), ("nX", p.nX - 1)):
        old = getattr(p, field)
        setattr(p, field, value)
        try:
            res = loop.simulate(x0, 0.1)
        finally:
            setattr(p, field, old)
        assert res.status == "bad_problem", field
        assert np.isnan(res.x).all() and np.isnan(res.u).all() and np.isnan(res.eta).all()
        assert res.t_end == 0.0 and res.n_rhs == 0 and res.n_steps == 0
    parent = np.ctypeslib.as_array(ctypes.cast(p.mono_parent, ctypes.POINTER(ctypes.c_int32)),
                                   shape=(p.nX,))
    J = np.ctypeslib.as_array(ctypes.cast(p.J_ij, ctypes.POINTER(ctypes.c_int32)),
                              shape=(p.nJ, 2))
    for table, k in ((parent, -1), (J, (0, 1))):
        saved = table[k].copy()
        table[k] = 2 if table is J else table[k] + 1  # another recipe / another entry
        try:
            assert loop.simulate(x0, 0.1).status == "bad_problem"
            with pytest.raises(Exception, match="bad_problem"):
                loop.jacobian(x0)
        finally:
            table[k] = saved
    assert loop.simulate(x0, 0.1).ok


def test_shared_coefficients_follow_every_set(plant):
    """effective_theta_shared is one read-only array until theta or masks is set; the loop
    reloads its pointers then, and runs like a new loop on the new coefficients."""
    target = _design(plant, TargetStructure(3), 1.0, seed=2)
    shared = target.effective_theta_shared
    assert shared is target.effective_theta_shared and not shared.flags.writeable
    np.testing.assert_array_equal(shared, target.effective_theta)
    loop = ClosedLoop(plant, target, OPTIONS)
    x0 = np.array([0.2, 0.0, 0.6])
    first = loop.simulate(x0, 0.5).x
    for change in ("masks", "theta"):
        if change == "masks":
            masks = target.masks
            masks[np.flatnonzero(masks)[5::3]] = False
            target.masks = masks
        else:
            target.theta = target.theta * 1.01
        assert target.effective_theta_shared is not shared
        shared = target.effective_theta_shared
        again = loop.simulate(x0, 0.5).x
        fresh = ClosedLoop(plant, target, OPTIONS).simulate(x0, 0.5).x
        np.testing.assert_array_equal(again, fresh)
        assert not np.array_equal(again, first)
        first = again


@pytest.mark.parametrize("defines, lists", [
    ((("CL_N; system", 3),), ()),
    ((("CL_N", "3); system(\"x\""),), ()),
    ((), (("CL_MONO(X) X", ((0, -1, 0),)),)),
    ((), (("CL_MONO", ((0, "-1) system(0"),)),)),
])
def test_build_prelude_takes_identifiers_and_integers_only(defines, lists):
    with pytest.raises(ValueError):
        native.load("closed_loop", defines, lists)


@pytest.fixture(scope="module")
def loop(plant):
    return ClosedLoop(plant, _design(plant, TargetStructure(3), 1.0, seed=4), OPTIONS)


@pytest.mark.parametrize("engine", ["native", "python"])
@pytest.mark.parametrize("kwargs, message", [
    ({"x0": [0.2, 0.0]}, "x0 has shape"),
    ({"x0": 0.2}, "x0 has shape"),
    ({"x0": [[0.2, 0.0, 0.6]]}, "x0 has shape"),
    ({"t_eval": [0.0, 0.5, 0.1, 1.0]}, r"non-decreasing: t_eval\[2\] = 0.1 < t_eval\[1\]"),
    ({"t_eval": [1.0, 0.5, 0.0]}, "non-decreasing"),
    ({"t_eval": []}, "non-empty 1-D"),
    ({"t_eval": [[0.0, 1.0]]}, "non-empty 1-D"),
    ({"t_eval": [0.0, np.inf]}, "not finite"),
    ({"t_eval": [0.0, np.nan, 1.0]}, "not finite"),
    ({"T": -1.0}, "horizon"),
    ({"T": np.inf}, "horizon"),
    ({"n_output": 0}, "n_output"),
    ({"n_output": 2.5}, "n_output"),
    ({"n_output": True}, "n_output"),
    ({"T": "1"}, "horizon"),
    ({"T": None}, "horizon"),
])
def test_bad_simulate_input_is_a_clear_error(plant, engine, kwargs, message):
    """Before: a descending grid extrapolated the dense output (status "ok", wrong numbers),
    T = -1 returned x0 everywhere, T = inf said "fmu_error", an empty grid was an IndexError,
    a scalar x0 filled every state, a short x0 was a numpy broadcast message."""
    loop = ClosedLoop(plant, _design(plant, TargetStructure(3), 1.0, seed=4), OPTIONS,
                      integrator=engine)
    args = {"x0": [0.2, 0.0, 0.6], "T": 1.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        loop.simulate(np.asarray(args.pop("x0")), args.pop("T"), **args)


@pytest.mark.parametrize("bad", [[0.5], 0, np.int64(0), [True], [1 + 0j], [2**70], [None],
                                 [[0]], ["0"], [np.nan]])
def test_bad_sensitivities_are_clear_errors(loop, bad):
    """helper-26: a scalar was a raw TypeError (len of an int), [True] ran as index 1,
    [1 + 0j] only warned, [2**70] was an OverflowError."""
    with pytest.raises(ValueError, match="must be"):
        loop.simulate(np.array([0.2, 0.0, 0.6]), 0.1, sensitivities=bad)


def test_bad_sensitivities_and_jacobian_points_are_clear_errors(loop):
    x0 = np.array([0.2, 0.0, 0.6])
    with pytest.raises(ValueError, match="must be integers"):
        loop.simulate(x0, 0.1, sensitivities=[0.5])
    whole = loop.simulate(x0, 0.1, sensitivities=[1.0, -1.0])  # whole floats are indices
    assert whole.parameters == (1, -1) and np.isfinite(whole.S).all()
    with pytest.raises(ValueError, match="x has shape"):
        loop.jacobian(x0[:2])  # before: read the two numbers after the end of the array
    with pytest.raises(ValueError, match="x has shape"):
        loop.jacobian(np.append(x0, 1.0))
    assert loop.simulate(x0, 0.1, sensitivities=np.array([0, -1])).ok


@pytest.mark.parametrize("kwargs", [{"rtol": -1.0}, {"rtol": 0.0}, {"atol": -1e-9},
                                    {"atol": 0.0}, {"atol": np.inf}, {"max_steps": 1.5},
                                    {"max_steps": np.inf}, {"max_steps": True},
                                    {"max_steps": np.True_}])
def test_bad_simulation_options_are_refused(kwargs):
    """atol = 0 sent scipy's first step to 0/0 (a false "fmu_error" from a zero state)."""
    with pytest.raises(ValueError):
        SimulationOptions(**kwargs)


def test_whole_float_max_steps_is_an_int_for_the_kernel(plant):
    """helper-26: max_steps = 1000.0 passed the options and was a raw ctypes TypeError in
    the native engine."""
    options = SimulationOptions(rtol=1e-8, atol=1e-10, max_steps=1000.0)
    assert options.max_steps == 1000 and isinstance(options.max_steps, int)
    target = _design(plant, TargetStructure(3), 1.0, seed=5)
    res = ClosedLoop(plant, target, options, integrator="native").simulate(
        np.array([0.2, 0.0, 0.6]), 0.1)
    assert res.ok


def test_kernel_refuses_a_bad_grid_it_is_given_directly(loop):
    """The kernel checks the grid itself (cheap, on the search's hot path): a descending or
    non-finite grid is BAD_PROBLEM with NaN outputs, whatever its caller checked."""
    lib, p = loop._lib, loop._problem
    loop._load_theta()
    x0 = np.array([0.2, 0.0, 0.6])
    for grid in ([0.0, 0.5, 0.1, 1.0], [0.0, np.nan, 1.0]):
        t = np.array(grid)
        N = len(t)
        X, U, E, info = (np.zeros((N, 3)), np.zeros((N, 1)), np.zeros((N, 3)),
                         np.full(5, 7.0))
        code = lib.cl_simulate_sens(ctypes.byref(p), x0.ctypes.data, 0.0, 1.0, N,
                                    t.ctypes.data, X.ctypes.data, U.ctypes.data, E.ctypes.data,
                                    None, None, None, info.ctypes.data)
        assert code == 7  # BAD_PROBLEM
        assert np.isnan(X).all() and np.isnan(U).all() and np.isnan(E).all()
        assert (info == 0).all()


def test_shared_coefficients_cannot_be_made_writeable(loop):
    """Not through the array, and not through its base (helper-26: a base that owned its
    data could be made writeable, and the native engine then ran other coefficients than
    theta said)."""
    shared = loop.target.effective_theta_shared
    with pytest.raises(ValueError):
        shared.flags.writeable = True
    base = shared.base
    assert not isinstance(base, np.ndarray) or not base.flags.owndata
    with pytest.raises((ValueError, TypeError)):
        base[0] = 1  # immutable


def test_plant_beyond_the_kernel_limits_runs_in_python(tmp_path):
    """18 states (the kernel takes 16): "auto" picks the python engine, "native" is a clear
    error.  Before: "native" was chosen, the kernel refused the problem, and the run returned
    "bad_problem" with the bytes of a freed buffer as its state."""
    from pyidapbc.fmu.build import build

    n = 9
    lines = ["model MassChain9", "  parameter Real k = 1.0;", "  parameter Real c = 0.5;",
             "  input Real u;"]
    lines += [f"  Real x{i}(start = 0.1);" for i in range(n)]
    lines += [f"  Real p{i}(start = 0.0);" for i in range(n)]
    lines += ["equation"]
    for i in range(n):
        left = f"x{i - 1}" if i else "0"
        right = f" - k * (x{i} - x{i + 1})" if i < n - 1 else ""
        lines.append(f"  der(x{i}) = p{i};")
        lines.append(f"  der(p{i}) = -k * (x{i} - {left}){right} - c * p{i}"
                     + (" + u;" if i == n - 1 else ";"))
    lines.append("end MassChain9;")
    mo = tmp_path / "MassChain9.mo"
    mo.write_text("\n".join(lines) + "\n")
    fmu = build(mo, tmp_path).fmu
    with Plant(fmu, mo) as plant:
        assert plant.n == 2 * n
        target = TargetSystem(TargetStructure(plant.n, "diagonal"),
                              PolynomialLibrary(plant.state_names, degree=2))
        theta = np.zeros(target.n_params)
        names = target.param_names
        for i, s in enumerate(plant.state_names):
            theta[names.index(f"H_d[{s}^2]")] = 0.5
            theta[names.index(f"R_d[{i},{i}][1]")] = 1.0
        target.theta = theta
        with pytest.raises(ValueError, match="at most 16 states"):
            ClosedLoop(plant, target, OPTIONS, integrator="native")
        loop = ClosedLoop(plant, target, OPTIONS)
        assert loop.integrator == "python"
        res = loop.simulate(np.full(plant.n, 0.1), 0.5, n_output=11)
        assert res.ok and np.isfinite(res.x).all()
