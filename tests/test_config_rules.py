"""Study validation beyond the schema's types (issue 11): expressions never evaluated, sizes
and workers against the machine, command-line values validated like the file's, physical
limits and warnings, the deterministic evaluation budget; the generated key reference."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import pytest

from pyidapbc.builder import build_plant, build_problem, build_task, problem_options
from pyidapbc.closed_loop import SimulationOptions
from pyidapbc.config import (
    TASKS,
    ConfigWarning,
    OrbitTaskConfig,
    RegulationTaskConfig,
    Study,
    cores,
    load_study,
    memory_estimate,
    reference,
)
from pyidapbc.config.sections import FAMILIES, Section
from pyidapbc.errors import ConfigError, UserError
from pyidapbc.study import _parser, study_from_args

from .test_config import MODEL, ROOT, STUDIES, base_study, write


def study_with(tmp_path: Path, **changes: Any) -> Path:
    """base_study() with dotted keys set."""
    data = copy.deepcopy(base_study())
    for key, value in changes.items():
        *tables, last = key.split("__")
        node = data
        for t in tables:
            node = node.setdefault(t, {})
        node[last] = value
    return write(tmp_path, data)


def error_of(path: Path, **kwargs: Any) -> str:
    with pytest.raises(ConfigError) as info:
        load_study(path, **kwargs)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    return msg


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pyidapbc.study", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120, check=False)


# ---------------------------------------------------------------------- expressions
def test_sympy_dictionary_payload_does_not_run(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    payload = f"__import__('os').system('touch {marker}') or q"
    path = study_with(tmp_path, dictionary={"family": "sympy", "expressions": ["q", payload]})
    msg = error_of(path)
    assert "dictionary.expressions[1]: cannot parse" in msg
    proc = cli(str(path), "--quick")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "dictionary.expressions[1]" in proc.stderr
    assert not marker.exists()


@pytest.mark.parametrize(("expressions", "fragment"), [
    (["q", "0"], "dictionary.expressions[1]: '0' is identically zero"),
    (["q", "q - q"], "dictionary.expressions[1]: 'q - q' is identically zero"),
    (["q", "log(0)"], "dictionary.expressions[1]: cannot parse 'log(0)': is not finite"),
    (["exp(exp(exp(1000)))"], "dictionary.expressions[0]: cannot parse"),
])
def test_sympy_terms_must_be_finite_and_nonzero(tmp_path: Path, expressions: list[str],
                                                fragment: str) -> None:
    """Before: log(0) and 1e999 ended in a traceback, 0 and exp(exp(exp(1000))) ran a
    whole study on a zero or NaN feature."""
    msg = error_of(study_with(tmp_path, dictionary={"family": "sympy",
                                                    "expressions": expressions}))
    assert fragment in msg, msg


def test_a_study_file_that_is_not_a_small_regular_file(tmp_path: Path) -> None:
    """A FIFO blocked the reader forever and /dev/zero filled the memory."""
    import os

    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    assert "is not a regular file" in error_of(fifo)
    assert "is not a regular file" in error_of(Path("/dev/zero"))
    assert "is a folder" in error_of(tmp_path)
    big = tmp_path / "big.toml"
    big.write_text("# comment\n" * 200_000)
    assert "larger than 1 MiB: not a study file" in error_of(big)
    long = study_with(tmp_path, name="n" * 201)
    assert "name: expected at most 200 letters" in error_of(long)


def test_state_names_that_are_keywords_or_sympy_names(tmp_path: Path) -> None:
    path = study_with(tmp_path, dictionary={"family": "sympy",
                                            "expressions": ["Q*q", "Q^2", "p**2/2", "sin(q)"]})
    s = load_study(path)
    from pyidapbc.builder import build_library

    lib = build_library(s)
    assert lib.names == ["Q*q", "Q^2", "p^2/2", "sin(q)"]


# ---------------------------------------------------------------------- the machine
def test_sizes_are_bounded_by_memory(tmp_path: Path) -> None:
    msg = error_of(study_with(tmp_path, simulation__n_output=10**9 + 1))
    assert "simulation.n_output: one closed-loop evaluation needs about" in msg
    assert "TiB" in msg and "of memory available on this machine" in msg
    msg = error_of(study_with(tmp_path, search__population=10**11))
    assert "search.population: 100000000000 individuals need about" in msg and "TiB" in msg
    # the check is of this machine: the same file validates without it (results folders)
    load_study(study_with(tmp_path, search__population=10**11), machine=False)
    est = memory_estimate(load_study(write(tmp_path, base_study())))
    assert 0 < est["evaluation"] < 1e8 and 0 < est["population"] < 1e8


def test_workers_are_capped_at_the_core_count(tmp_path: Path) -> None:
    n = cores()
    msg = error_of(study_with(tmp_path, search__workers=n + 1))
    assert f"search.workers: {n + 1} evaluation processes on a machine with {n} CPU cores" in msg
    assert "search.oversubscribe = true (--oversubscribe)" in msg
    s = load_study(study_with(tmp_path, search__workers=n + 1, search__oversubscribe=True))
    assert s.search.n_workers == n + 1
    assert load_study(study_with(tmp_path, search__workers=0)).search.n_workers == n


def args_of(*argv: str) -> Any:
    return study_from_args(_parser().parse_args(list(argv)))


def test_command_line_values_are_validated_like_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, base_study())
    for argv, expected in [
        (["--seed", "99999999999999999999"],
         "search.seed (--seed): expected an integer in 0..4294967295, got 99999999999999999999"),
        (["--seed", "-5"], "search.seed (--seed): expected an integer in 0..4294967295, got -5"),
        (["--workers", "-1"], "search.workers (--workers): expected an integer >= 0, got -1"),
        (["--workers", "1000"], "search.workers (--workers): 1000 evaluation processes"),
    ]:
        with pytest.raises(ConfigError) as info:
            args_of(str(path), *argv)
        assert str(info.value).startswith(f"{path}: {expected}"), str(info.value)
    assert args_of(str(path), "--workers", "0").search.n_workers == cores()  # all cores
    assert args_of(str(path)).search.n_workers == 1  # the file's value
    many = str(cores() + 2)
    assert args_of(str(path), "--workers", many, "--oversubscribe").search.n_workers == int(many)
    assert args_of(str(path), "--seed", "7", "--quick").search.seed == 7
    # --dask: the cluster's workers are not this machine's cores
    assert args_of(str(path), "--workers", "1000", "--dask", "tcp://x:1").search.workers == 1000
    proc = cli(str(path), "--out", "")  # an unset shell variable: was output.dir, silently
    assert proc.returncode == 2 and proc.stderr.strip() == \
        "error: --out: an empty folder name (leave --out out to use output.dir)", proc.stderr
    proc = cli(str(path), "--seed", "99999999999999999999")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "search.seed (--seed)" in proc.stderr


# ---------------------------------------------------------------------- physics
@pytest.mark.parametrize("horizon", [1e300, 1e-300, 1e10])
def test_meaningless_horizons(tmp_path: Path, horizon: float) -> None:
    msg = error_of(study_with(tmp_path, task__horizon=horizon))
    assert f"task.horizon: {horizon:g} s is not a physical horizon" in msg


def test_step_limit_and_step_budget_must_fit_the_horizon(tmp_path: Path) -> None:
    msg = error_of(study_with(tmp_path, simulation__max_step=1e-6))
    assert "simulation.max_step: 1e-06 s needs at least 1000000 steps over the horizon 1 s, " \
        "more than simulation.max_steps = 20000" in msg
    s = load_study(study_with(tmp_path, simulation__max_step=1e-6,
                              simulation__max_steps=2_000_000, simulation__time_budget=400.0))
    assert s.simulation.max_steps == 2_000_000


def test_negative_or_zero_mass_warns(tmp_path: Path) -> None:
    with pytest.warns(ConfigWarning, match=r"plant\.parameters\.m: -1 kg: a negative value"):
        s = load_study(study_with(tmp_path, plant__parameters={"m": -1.0}))
    assert len(s.warnings) == 1 and s.warnings[0].startswith(str(tmp_path / "study.toml"))
    with pytest.warns(ConfigWarning, match=r"plant\.parameters\.k: -1 is the opposite sign"):
        load_study(study_with(tmp_path, plant__parameters={"k": -1.0}))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        assert load_study(write(tmp_path, base_study())).warnings == ()


def test_the_unused_finite_difference_step_warns(tmp_path: Path) -> None:
    with pytest.warns(ConfigWarning, match=r"refine\.fd_step: no longer used"):
        s = load_study(study_with(tmp_path, refine__fd_step=1e-4))
    assert s.refine.fd_step == 1e-4


def test_sparse_iter_above_max_iter_warns(tmp_path: Path) -> None:
    """A helper's trial: sparse_iter = 1000 with max_iter = 60 ran 60, silently."""
    with pytest.warns(ConfigWarning, match=r"refine\.sparse_iter: 1000 > max_iter = 60: each "
                      r"sparse pass runs at most 60 iterations"):
        s = load_study(study_with(tmp_path, refine__sparse_iter=1000, refine__max_iter=60))
    assert s.refine.sparse_iter == 1000
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        load_study(study_with(tmp_path, refine__sparse_iter=60, refine__max_iter=60))
        # the default sparse_iter (40) above a small max_iter: not the user's doing, no warning
        load_study(study_with(tmp_path, refine__max_iter=20))


@pytest.fixture(scope="module")
def limited_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The microactuator with min/max declared: m >= 0, 0 <= q <= 1."""
    from pyidapbc.fmu.build import build

    folder = tmp_path_factory.mktemp("limited")
    text = MODEL.read_text(encoding="utf-8")
    text = text.replace('parameter Real m(unit = "kg")', 'parameter Real m(unit = "kg", min = 0)')
    text = text.replace('output Real q(start = q_start, fixed = true, unit = "m")',
                        'output Real q(start = q_start, fixed = true, unit = "m", min = 0, '
                        'max = 1)')
    model = folder / "Microactuator.mo"
    model.write_text(text, encoding="utf-8")
    return build(model, folder / "out").fmu


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("plant__parameters", {"m": -1.0},
     "plant.parameters.m: -1 is below the minimum 0 that Microactuator declares for 'm'"),
    ("task__q_star", 1.5, "task.q_star: 1.5 is above the maximum 1 that Microactuator declares"),
    ("task__x0", {"q": -0.1, "p": 0.0}, "task.x0.q: -0.1 is below the minimum 0"),
    ("task__learn_x0", {"q": [-1.0, 0.5]}, "task.learn_x0.q: -1 is below the minimum 0"),
])
def test_declared_limits_are_respected(tmp_path: Path, limited_fmu: Path, key: str,
                                       value: Any, expected: str) -> None:
    fine = study_with(tmp_path, plant__fmu=str(limited_fmu))
    assert load_study(fine).plant.fmu_info.limits["q"] == (0.0, 1.0)
    data: dict[str, Any] = {"plant__fmu": str(limited_fmu), "task__domain": {}, key: value}
    msg = error_of(study_with(tmp_path, **data))
    assert expected in msg, msg


def test_unreachable_set_point_names_q_star(tmp_path: Path) -> None:
    """q* = 0.7 > q0: no charge holds the plate there (the equilibrium does not exist)."""
    data = base_study()
    data["task"] = {"kind": "regulation", "horizon": 1.0, "q_star": 0.7}
    s = load_study(write(tmp_path, data))
    plant = build_plant(s)
    try:
        with pytest.raises(UserError, match=r"study\.toml: task\.q_star: no input holds the plant "
                                             r"at q = 0\.7"):
            build_task(s, plant)
    finally:
        plant.close()


# ---------------------------------------------------------------------- the budget
def test_the_evaluation_budget_is_a_step_count(tmp_path: Path) -> None:
    path = study_with(tmp_path, simulation__max_steps=10, simulation__max_step=math.inf)
    s = load_study(path)
    options = problem_options(s).simulation
    assert (options.max_steps, options.time_budget, options.max_step) == (10, 10.0, math.inf)
    problem = build_problem(s)
    try:
        runs = [problem.loop.simulate(problem.x0_base, 1.0) for _ in range(2)]
    finally:
        problem.close()
    assert [r.status for r in runs] == ["max_steps", "max_steps"]
    assert runs[0].t_end == runs[1].t_end and runs[0].n_steps == runs[1].n_steps


def test_a_wall_clock_limit_below_the_step_budget_warns(tmp_path: Path) -> None:
    """time_budget must sit far above what max_steps steps take, or the wall clock (the
    machine's speed) decides which runs fail."""
    with pytest.warns(ConfigWarning, match=r"simulation\.time_budget: 0\.5 s is not far above "
                      r"the 2 s that simulation\.max_steps = 20000 steps may take"):
        load_study(study_with(tmp_path, simulation__time_budget=0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        load_study(study_with(tmp_path, simulation__time_budget=2.0))
        load_study(study_with(tmp_path, simulation__time_budget=math.inf,
                              simulation__max_steps=10**8))


def test_runs_stopped_by_the_wall_clock_are_counted_and_reported(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The same seed gives the same result unless the wall clock stopped runs: those are
    counted per generation (history.csv) and reported, never silently mixed in."""
    from pyidapbc.search.run import search
    from pyidapbc.study import _warn_wall_clock_stops

    def generation(**changes: Any) -> list[dict]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConfigWarning)
            s = load_study(study_with(tmp_path, search__population=4, **changes))
        problem = build_problem(s)
        try:
            return search(problem, "nsga2", ("n_gen", 1), population=4, seed=3).history
        finally:
            problem.close()

    slow = generation(simulation__time_budget=1e-9)  # every run is stopped by the clock
    assert slow[0]["wall_clock_stops"] == 4
    fine = generation()
    assert fine[0]["wall_clock_stops"] == 0

    def numbers(rows: list[dict]) -> list[dict]:  # without the wall times
        return [{k: v for k, v in r.items() if k not in ("seconds", "slowest")} for r in rows]

    assert numbers(fine) == numbers(generation())  # the same seed, the same result
    with pytest.warns(ConfigWarning, match="simulation.time_budget"):
        s = load_study(study_with(tmp_path, simulation__time_budget=1e-9))
    with caplog.at_level("WARNING", logger="pyidapbc"):
        assert _warn_wall_clock_stops(s, slow) == 4
    assert "4 evaluation(s) were stopped by the wall-clock safety limit simulation.time_budget " \
        "= 1e-09 s before simulation.max_steps = 20000 steps" in caplog.text
    assert _warn_wall_clock_stops(s, fine) == 0


def test_simulation_options_have_one_convention() -> None:
    for bad in ({"max_step": 0.0}, {"time_budget": 0.0}, {"max_steps": 0}):
        with pytest.raises(ValueError, match="must be > 0"):
            SimulationOptions(**bad)  # type: ignore[arg-type]
    s = load_study(STUDIES / "orbit.toml")
    d = SimulationOptions()
    fresh = Study.from_dict({k: v for k, v in s.to_dict().items() if k != "simulation"}, s.path)
    sim = fresh.simulation
    assert (sim.rtol, sim.atol, sim.max_step, sim.time_budget, sim.max_steps) == \
        (d.rtol, d.atol, d.max_step, d.time_budget, d.max_steps)


# ---------------------------------------------------------------------- the schema
def test_a_class_per_task_kind() -> None:
    reg, orb = load_study(STUDIES / "regulation.toml"), load_study(STUDIES / "orbit.toml")
    assert type(reg.task) is RegulationTaskConfig and type(orb.task) is OrbitTaskConfig
    assert set(reg.task.weights) == {"gamma1", "alpha3", "alpha_final"}
    assert set(orb.task.weights) == {"alpha1", "lambda1", "alpha2", "lambda2", "alpha3",
                                     "alpha4", "gamma1", "gamma2", "gamma3"}
    assert reg.search.require_certificate and not orb.search.require_certificate


def test_updated_names_the_source(tmp_path: Path) -> None:
    s = load_study(write(tmp_path, base_study()))
    assert s.updated({"search.seed": 3}).search.seed == 3 and s.search.seed == 0
    with pytest.raises(ConfigError, match=r"search\.population \(my notebook\): expected an "):
        s.updated({"search.population": 1}, {"search.population": "my notebook"})
    with pytest.raises(ConfigError, match=r"search\.population: expected an integer >= 4"):
        s.updated({"search.population": 1})


def _sections() -> list[type[Section]]:
    out: list[type[Section]] = [Study]
    for f in Study.model_fields.values():
        if isinstance(f.annotation, type) and issubclass(f.annotation, Section):
            out.append(f.annotation)
    return out + list(TASKS.values()) + list(FAMILIES.values())


def test_every_key_is_documented_in_the_generated_reference() -> None:
    text = reference()
    for model in _sections():
        for name, f in model.model_fields.items():
            if name in ("kind", "family") or (model is Study and name not in ("name",
                                                                              "description")):
                continue
            key = f.alias or name
            assert f.description, f"{model.__name__}.{key} has no description"
            assert f"    {key} " in text, key
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.config"], capture_output=True,
                          text=True, cwd=ROOT, timeout=60, check=True)
    assert proc.stdout == text


@pytest.mark.parametrize(("study", "degree", "hint"), [
    ("inertia_wheel_pendulum", 4, 'not a polynomial: family = "trigonometric" or "sympy"'),
    ("regulation", 2, "e.g. a higher degree")])
def test_a_seed_outside_the_dictionary_says_how_to_widen_it(tmp_path, study, degree, hint):
    """Before: "e.g. a higher degree" also for an energy with cos(q1), which no polynomial
    degree holds (a helper's new-user trial)."""
    from pyidapbc.config import load_study
    from pyidapbc.study import check_seed_hamiltonian

    text = (STUDIES / f"{study}.toml").read_text().replace('"../', f'"{ROOT}/')
    lines, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.strip() == "[dictionary]"
            if skip:
                lines += ["[dictionary]", 'family = "polynomial"', f"degree = {degree}"]
                continue
        if not skip:
            lines.append(line)
    path = tmp_path / f"{study}.toml"
    path.write_text("\n".join(lines) + "\n")
    s = load_study(path)
    with pytest.raises(UserError) as err:
        check_seed_hamiltonian(s, build_problem(s))
    assert "search.seed_hamiltonian: H is not in the dictionary" in str(err.value)
    assert hint in str(err.value), str(err.value)
