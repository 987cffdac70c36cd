"""Study configuration: a TOML file validated against one schema into immutable objects.

``load_study(path)`` reads a study file with :mod:`tomllib`, validates it with pydantic v2
models (``extra="forbid"``; one class per table, one per task kind and dictionary family) and
returns a :class:`Study`.  Any problem raises :class:`~pyidapbc.errors.ConfigError` with one
line ``<file>: <dotted.key>: <what is wrong>`` (unknown keys with a did-you-mean hint);
physically doubtful values give a :class:`ConfigWarning`.  State and parameter names, and the
``min``/``max`` a model declares, are checked against the FMU's ``modelDescription.xml``;
sizes against this machine (:func:`check_machine`).

The keys, their defaults and meanings live in the schema's fields; ``python -m
pyidapbc.config`` prints the reference generated from them (:func:`reference`).  The domain
objects (plant, dictionary, target structure, task, problem) are built from a study by
:mod:`pyidapbc.builder`, never by the study itself.

Why pydantic: it is the most used and best kept of the three candidates (pydantic v2, msgspec,
attrs + cattrs), its discriminated unions give the class per task kind and dictionary family
with no string checks, ``extra="forbid"`` refuses unknown keys, field metadata carry the
descriptions for the generated reference, and validation context lets a field be checked
against the FMU read earlier in the same file; msgspec's errors and hooks are coarser, and
cattrs would need the unknown-key and union handling written by hand.
"""

from __future__ import annotations

from .checks import available_memory, check_machine, cores, memory_estimate
from .doc import reference
from .fmuinfo import FmuInfo
from .refine import RefineConfig
from .schema import ConfigWarning, Study, load_study
from .sections import (
    ALGORITHMS,
    FAMILIES,
    OBJECTIVES,
    CertificateConfig,
    DictionaryConfig,
    IdentifyConfig,
    OutputConfig,
    PlantConfig,
    PolynomialDictionary,
    ReferenceConfig,
    SearchConfig,
    SimulationConfig,
    SympyDictionary,
    TargetConfig,
    TrigonometricDictionary,
)
from .tasks import TASKS, OrbitTaskConfig, RegulationTaskConfig, TaskBase, TaskConfig

__all__ = [
    "ALGORITHMS",
    "FAMILIES",
    "OBJECTIVES",
    "TASKS",
    "CertificateConfig",
    "ConfigWarning",
    "DictionaryConfig",
    "FmuInfo",
    "IdentifyConfig",
    "OrbitTaskConfig",
    "OutputConfig",
    "PlantConfig",
    "PolynomialDictionary",
    "ReferenceConfig",
    "RefineConfig",
    "RegulationTaskConfig",
    "SearchConfig",
    "SimulationConfig",
    "Study",
    "SympyDictionary",
    "TargetConfig",
    "TaskBase",
    "TaskConfig",
    "TrigonometricDictionary",
    "available_memory",
    "check_machine",
    "cores",
    "load_study",
    "memory_estimate",
    "reference",
]
