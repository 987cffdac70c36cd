"""The study: every table of the file in one validated, immutable object, and its reading
from TOML (:func:`load_study`) and from a dictionary (:meth:`Study.from_dict`)."""

from __future__ import annotations

import json
import math
import re
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import (
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from ..errors import ConfigError, deferred_signals
from .errors import to_config_error
from .fields import Ctx, Default, Text, ctx_of, fail
from .refine import RefineConfig
from .sections import (
    CertificateConfig,
    DictionaryConfig,
    OutputConfig,
    PlantConfig,
    PolynomialDictionary,
    ReferenceConfig,
    SearchConfig,
    Section,
    SimulationConfig,
    TargetConfig,
)
from .tasks import TASKS, TaskConfig

QUICK_POPULATION = 8
QUICK_GENERATIONS = 2
QUICK_MAX_ITER = 5
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,199}")  # a folder name


#: The largest study file read (a study is a few kB; this bounds what parsing may cost).
MAX_STUDY_BYTES = 1 << 20

#: Wall seconds per integrator step on a slow, shared machine (10x the ~1e-5 s measured):
#: ``simulation.time_budget`` below ``max_steps`` times this gets a warning.
SECONDS_PER_STEP = 1e-4


class ConfigWarning(UserWarning):
    """A valid but physically doubtful study value (``<file>: <key>: <why>``)."""


class Study(Section):
    """A validated study: every table of the file; ``path`` and ``toml_text`` say where it
    came from.  Relative paths are resolved against the study file's folder, except the
    *default* results folder ``results/<name>``, relative to the current folder."""

    name: Annotated[str, Text(), Default("the study file's name without .toml"), Field(
        description="letters, digits, '_', '-', '.': names the results folder")] = "study"
    description: Annotated[str, Text(), Field(description="for reports")] = ""
    plant: PlantConfig
    task: TaskConfig
    dictionary: DictionaryConfig = PolynomialDictionary()
    target: TargetConfig = TargetConfig()
    simulation: SimulationConfig = SimulationConfig()
    search: SearchConfig
    refine: RefineConfig = RefineConfig()
    certificate: CertificateConfig = CertificateConfig()
    reference: ReferenceConfig = ReferenceConfig()
    output: OutputConfig
    _path: Path | None = PrivateAttr(default=None)
    _label: str = PrivateAttr(default="<study>")
    _toml_text: str = PrivateAttr(default="")
    _warnings: tuple[str, ...] = PrivateAttr(default=())

    @model_validator(mode="before")
    @classmethod
    def _computed_defaults(cls, data: Any, info: ValidationInfo) -> Any:
        """Defaults that depend on other keys: name, tables that are needed, the certificate
        requirement of the task's kind, the results folder."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        data.setdefault("name", ctx_of(info).stem)
        for key in ("plant", "task", "search", "output"):
            data.setdefault(key, {})
        task, search, output = data["task"], data["search"], data["output"]
        kind = task.get("kind") if isinstance(task, dict) else None
        if isinstance(search, dict) and "require_certificate" not in search and \
                isinstance(kind, str) and kind in TASKS:
            data["search"] = search | {"require_certificate": TASKS[kind].certificate_default}
        if isinstance(output, dict) and "dir" not in output and isinstance(data["name"], str):
            data["output"] = output | {"dir": str(Path.cwd() / "results" / data["name"])}
        return data

    @field_validator("name")
    @classmethod
    def _folder_name(cls, name: str) -> str:
        if not _NAME_RE.fullmatch(name):
            shown = name if len(name) <= 60 else f"{name[:40]}... ({len(name)} characters)"
            raise fail(f"expected at most 200 letters, digits, '_', '-' or '.' (used as a "
                       f"folder name), got {shown!r}")
        return name

    @model_validator(mode="after")
    def _across_tables(self, info: ValidationInfo) -> Study:
        self.task.check_study(self)
        sim = self.simulation
        steps = self.task.horizon / sim.max_step
        if steps > sim.max_steps:
            raise fail(f"{sim.max_step:g} s needs at least {math.ceil(steps)} steps over the "
                       f"horizon {self.task.horizon:g} s, more than simulation.max_steps = "
                       f"{sim.max_steps}", "simulation.max_step")
        floor = sim.max_steps * SECONDS_PER_STEP
        if sim.time_budget < floor:
            ctx_of(info).warnings.append((
                "simulation.time_budget",
                f"{sim.time_budget:g} s is not far above the {floor:g} s that "
                f"simulation.max_steps = {sim.max_steps} steps may take ({SECONDS_PER_STEP:g} s "
                "per step on a slow machine): runs stopped by the wall clock make the results "
                "depend on the machine; raise time_budget (inf: none)"))
        seed_h, plant = self.search.seed_hamiltonian, self.plant
        if seed_h is not None and seed_h not in plant.output_names:
            raise fail(f"{seed_h!r} is not an output of {plant.fmu.name} (outputs other "
                       f"than states: {', '.join(plant.output_names) or 'none'})",
                       "search.seed_hamiltonian")
        if seed_h is not None and plant.model is None:
            raise fail("needs plant.model (the symbolic twin)", "search.seed_hamiltonian")
        needs = {"best_matching": "matching", "best_task": "task"}
        for k, sel in enumerate(self.refine.select):
            obj = needs.get(sel)
            if obj is not None and obj not in self.search.objectives:
                raise fail(f"{sel!r} needs {obj!r} in search.objectives (got "
                           f"{', '.join(self.search.objectives)})", f"refine.select[{k}]")
        return self

    # -- where it came from --------------------------------------------------------------------
    @property
    def path(self) -> Path | None:
        """The study file (resolved), if any."""
        return self._path

    @property
    def label(self) -> str:
        """The study file as named by the user (errors start with it)."""
        return self._label

    @property
    def toml_text(self) -> str:
        return self._toml_text

    @property
    def warnings(self) -> tuple[str, ...]:
        """One line per physically doubtful value (see :class:`ConfigWarning`)."""
        return self._warnings

    @property
    def state_names(self) -> tuple[str, ...]:
        """The plant's states, in the FMU's order."""
        return self.plant.state_names

    # -- copies --------------------------------------------------------------------------------
    def quick(self) -> Study:
        """A copy for smoke runs (``--quick``): at most 8 individuals, 2 generations,
        5 refinement iterations (also per sparse pass), the plain sparse path only (if it is
        one of ``refine.sparse_paths``: at 5 iterations per pass the refit path was measured
        to find no good design where the plain one did), the long co-simulation run at the
        first step of ``output.long_run_steps`` only, written to ``<output.dir>-quick``
        (idempotent)."""
        out = self.output.dir
        s, r = self.search, self.refine
        return self.model_copy(update={
            "search": s.model_copy(update={"population": min(s.population, QUICK_POPULATION),
                                           "generations": min(s.generations,
                                                              QUICK_GENERATIONS)}),
            "refine": r.model_copy(update={"max_iter": min(r.max_iter, QUICK_MAX_ITER),
                                           "sparse_iter": min(r.sparse_iter, QUICK_MAX_ITER),
                                           "sparse_paths": tuple(
                                               p for p in r.sparse_paths if p == "plain")
                                           or r.sparse_paths}),
            "output": self.output.model_copy(update={
                "dir": out if out.name.endswith("-quick") else out.with_name(out.name + "-quick"),
                "long_run_steps": self.output.long_run_steps[:1]}),
        })

    def updated(self, changes: Mapping[str, Any], sources: Mapping[str, str] | None = None
                ) -> Study:
        """A copy with ``changes`` (dotted key -> value) validated like the file; an error
        names the key and, from ``sources`` (key -> e.g. ``"--seed"``), where it came from."""
        data = self.to_dict()
        for key, value in changes.items():
            *tables, last = key.split(".")
            node = data
            for t in tables:
                node = node.setdefault(t, {})
            node[last] = value
        try:
            return Study.from_dict(data, self.path and self._label, self.toml_text)
        except ConfigError as exc:
            source = (sources or {}).get(exc.key or "")
            if source is None:
                raise
            raise ConfigError(exc.file, f"{exc.key} ({source})", exc.message) from None

    # -- as data -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """All values (defaults filled in, paths absolute) in the layout of the study file;
        JSON-serialisable (``inf`` becomes ``Infinity``) and accepted by :meth:`from_dict`."""
        with deferred_signals():  # the tagged unions' discriminators would swallow a Ctrl-C
            out = _plain(self.model_dump(by_alias=True, exclude_none=True))
        if not out.get("reference"):
            out.pop("reference", None)
        return out

    def to_json(self) -> str:
        """:meth:`to_dict` as indented JSON."""
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], path: str | Path | None = None,
                  toml_text: str = "", *, warn: bool = False) -> Study:
        """Validate a parsed study (e.g. :meth:`to_dict` output); relative paths are resolved
        against ``path``'s folder (default: the current folder).  ``warn`` issues a
        :class:`ConfigWarning` per physically doubtful value."""
        label = str(path) if path is not None else "<study>"
        base = Path(path).resolve().parent if path is not None else Path.cwd()
        ctx = Ctx(label, base, Path(path).stem if path is not None else "study")
        if not isinstance(data, Mapping):
            raise ConfigError(label, None, f"expected a table of tables, got {type(data).__name__}")
        try:  # the tagged unions' discriminators would swallow a Ctrl-C (deferred_signals)
            with deferred_signals():
                study = cls.model_validate(dict(data), context={"ctx": ctx})
        except ValidationError as exc:
            raise to_config_error(exc, label, cls) from None
        study._path = Path(path).resolve() if path is not None else None
        study._label = label
        study._toml_text = toml_text
        study._warnings = tuple(f"{label}: {key}: {message}" for key, message in ctx.warnings)
        if warn:
            for line in study._warnings:
                warnings.warn(line, ConfigWarning, stacklevel=2)
        return study


def _plain(v: Any) -> Any:
    """JSON-ready: paths as strings, tuples as lists."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return str(v) if isinstance(v, Path) else v


def load_study(path: str | Path, *, machine: bool = True) -> Study:
    """Read and validate a study file (ConfigError on any problem, a ConfigWarning per
    doubtful value); ``machine`` also checks it against this machine's cores and memory
    (:func:`pyidapbc.config.checks.check_machine`)."""
    p = Path(path)
    label = str(path)
    try:
        if p.exists() and not p.is_file():  # a folder, FIFO or device: reading could block
            what = "a folder" if p.is_dir() else "not a regular file"
            raise ConfigError(label, None, f"is {what}, expected a .toml study file")
        with open(p, "rb") as fh:
            raw = fh.read(MAX_STUDY_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(label, None, "no such study file") from None
    except OSError as exc:
        raise ConfigError(label, None, f"cannot read the study file: {exc.strerror}") from None
    if len(raw) > MAX_STUDY_BYTES:
        raise ConfigError(label, None, f"larger than {MAX_STUDY_BYTES >> 20} MiB: not a study "
                          "file (they are a few kB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(label, None, f"not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)\s*$", msg)
        if m:
            where: str | None = f"line {m.group(1)}, column {m.group(2)}"
            msg = msg[: m.start()]
        else:
            where = "end of file" if "end of document" in msg else None
        raise ConfigError(label, where, f"invalid TOML: {msg}") from None
    study = Study.from_dict(data, p, text, warn=True)
    if machine:
        from .checks import check_machine

        check_machine(study)
    return study
