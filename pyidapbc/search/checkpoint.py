"""Search checkpoints that cannot execute code: numbers in a numpy ``.npz``, nothing pickled.

A checkpoint is one zip archive (``checkpoint.npz``) of plain numeric arrays, read with
``allow_pickle=False``, plus one entry ``meta`` holding UTF-8 JSON: the format version, the
identity of the study (:func:`save` ``identity``: the resolved study with the FMU and model
replaced by their SHA-256), the algorithm's class and scalar state (generation counters, the
termination's progress, the random generator's bit-generator state), the search history and
counters.  The arrays are the populations the algorithm carries between generations: ``X``,
``F``, ``G``, ``H`` and every per-individual attribute its selection reads (``rank``,
``crowding``, NSGA-III's ``niche`` and ``dist_to_niche``), and the algorithm-specific state:
NSGA-III's normalization (ideal, worst, nadir, extreme points) and its survival optimum,
MOEA/D's ideal point.

:func:`restore` puts that state into a freshly set up algorithm of the same kind, so a resumed
run continues exactly where the checkpoint was taken.  Anything else (an old pickle, a
truncated or random file, another study's checkpoint, other algorithm or sizes) is refused
with a one-line :class:`CheckpointError`.
"""

from __future__ import annotations

import io
import json
import math
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError

FORMAT = "pyidapbc-checkpoint"
VERSION = 1
NAME = "checkpoint.npz"
#: The pickle checkpoint of pyidapbc <= 0.1 (never loaded: unpickling can run code).
LEGACY_NAME = "checkpoint.pkl"
#: Largest uncompressed size of a checkpoint accepted for reading.
MAX_BYTES = 1 << 30
_POPULATION_KEYS = ("X", "F", "G", "H")


class CheckpointError(UserError):
    """A checkpoint that cannot be resumed (unreadable, of another study or algorithm)."""


@dataclass
class Checkpoint:
    """What a checkpoint holds besides the algorithm's state."""

    generation: int = 0
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0
    failures: int = 0
    identity: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict, repr=False)
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


# ====================================================================== algorithm state
def _kind(algorithm: Any) -> str:
    """The supported algorithm family of ``algorithm`` (by pymoo class, subclasses too)."""
    from pymoo.algorithms.moo.moead import MOEAD
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.algorithms.moo.nsga3 import NSGA3

    if isinstance(algorithm, NSGA3):
        return "nsga3"
    if isinstance(algorithm, MOEAD):
        if not hasattr(algorithm, "indices"):  # the loop-wise MOEA/D keeps a generator
            raise TypeError("checkpoints need the batch MOEA/D of pyidapbc.search.run")
        return "moead"
    if isinstance(algorithm, NSGA2):
        return "nsga2"
    if type(algorithm).__name__ == "AGEMOEA":  # importing pymoo's module needs numba
        return "age"
    raise TypeError(f"checkpoints support NSGA2, NSGA3, AGEMOEA and MOEA/D, not "
                    f"{type(algorithm).__name__}")


def _population_arrays(prefix: str, pop: Any) -> dict[str, np.ndarray]:
    """X, F, G, H and the numeric per-individual attributes of ``pop`` as arrays."""
    out = {f"{prefix}.{k}": np.asarray(pop.get(k), dtype=float) for k in _POPULATION_KEYS}
    keys = sorted({k for ind in pop for k in ind.data})
    for k in keys:
        values = [ind.data.get(k, math.nan) for ind in pop]
        if not all(isinstance(v, (int, float, np.integer, np.floating, bool, np.bool_))
                   for v in values):
            raise TypeError(f"individual attribute {k!r} is not a number: cannot checkpoint")
        kind = int if all(isinstance(v, (int, np.integer)) for v in values) else float
        out[f"{prefix}.data.{k}"] = np.asarray(values, dtype=kind)
    return out


def _population(arrays: dict[str, np.ndarray], prefix: str, problem: Any) -> Any:
    from pymoo.core.population import Population

    n = len(arrays[f"{prefix}.X"])
    widths = {"X": problem.n_var, "F": problem.n_obj, "G": problem.n_ieq_constr,
              "H": problem.n_eq_constr}
    args: list[Any] = []
    for k in _POPULATION_KEYS:
        a = arrays[f"{prefix}.{k}"]
        if a.shape != (n, widths[k]) or n == 0:
            raise ValueError(f"{prefix}.{k} has shape {a.shape}")
        args += [k, a]
    pop = Population.new(*args)
    head = f"{prefix}.data."
    for key, a in arrays.items():
        if key.startswith(head):
            if a.shape != (n,):
                raise ValueError(f"{key} has shape {a.shape}")
            values = [int(v) for v in a] if a.dtype.kind in "iu" else [float(v) for v in a]
            pop.set(key[len(head):], np.array(values, dtype=object) if a.dtype.kind in "iu"
                    else a.astype(float))
    return pop


def _optional(arrays: dict[str, np.ndarray], key: str, shape: tuple[int, ...]) \
        -> np.ndarray | None:
    a = arrays.get(key)
    if a is not None and a.shape != shape:
        raise ValueError(f"{key} has shape {a.shape}")
    return a


def algorithm_state(algorithm: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The JSON scalars and the arrays of a set-up algorithm after a generation."""
    kind = _kind(algorithm)
    term = algorithm.termination
    meta: dict[str, Any] = {
        "kind": kind, "class": type(algorithm).__name__,
        "n_iter": int(algorithm.n_iter), "is_initialized": bool(algorithm.is_initialized),
        "n_eval": int(getattr(algorithm.evaluator, "n_eval", 0)),
        "termination": {"class": type(term).__name__, "perc": float(term.perc),
                        "force": bool(term.force_termination)},
        "random_state": algorithm.random_state.bit_generator.state,
        "pop_size": int(algorithm.pop_size), "n_var": int(algorithm.problem.n_var),
        "n_obj": int(algorithm.problem.n_obj),
    }
    arrays = _population_arrays("pop", algorithm.pop)
    if kind == "nsga3":
        norm = algorithm.survival.norm
        for name in ("ideal_point", "worst_point", "nadir_point", "extreme_points"):
            value = getattr(norm, name)
            if value is not None:
                arrays[f"nsga3.{name}"] = np.asarray(value, dtype=float)
        if algorithm.survival.opt is not None:
            arrays |= _population_arrays("nsga3.opt", algorithm.survival.opt)
    elif kind == "moead":
        arrays["moead.ideal"] = np.asarray(algorithm.ideal, dtype=float)
    return meta, arrays


def restore(algorithm: Any, checkpoint: Checkpoint, path: Path) -> None:
    """Put the state of ``checkpoint`` into ``algorithm`` (set up like the checkpointed one:
    same class, sizes and termination); a :class:`CheckpointError` if it does not fit."""
    meta, arrays = checkpoint.meta, checkpoint.arrays
    kind = _kind(algorithm)
    want = {"kind": kind, "pop_size": int(algorithm.pop_size),
            "n_var": int(algorithm.problem.n_var), "n_obj": int(algorithm.problem.n_obj),
            "termination.class": type(algorithm.termination).__name__}
    have = {"kind": meta.get("kind"), "pop_size": meta.get("pop_size"),
            "n_var": meta.get("n_var"), "n_obj": meta.get("n_obj"),
            "termination.class": (meta.get("termination") or {}).get("class")}
    diff = [f"{k} {have[k]!r} (this run: {want[k]!r})" for k in want if have[k] != want[k]]
    if diff:
        raise CheckpointError(f"{path}: a checkpoint of a different search: {', '.join(diff)}")
    try:
        problem = algorithm.problem
        m = int(problem.n_obj)
        pop = _population(arrays, "pop", problem)
        state = meta["random_state"]
        if not isinstance(state, dict) or state.get("bit_generator") != \
                algorithm.random_state.bit_generator.state["bit_generator"]:
            raise ValueError("random generator of another kind")
        algorithm.random_state.bit_generator.state = state
        algorithm.pop = pop
        algorithm.n_iter = _int(meta["n_iter"])
        algorithm.is_initialized = bool(meta["is_initialized"])
        algorithm.start_time = time.time()
        if hasattr(algorithm.evaluator, "n_eval"):
            algorithm.evaluator.n_eval = _int(meta["n_eval"])
        term = meta["termination"]
        algorithm.termination.perc = float(term["perc"])
        algorithm.termination.force_termination = bool(term["force"])
        if kind == "nsga3":
            norm = algorithm.survival.norm
            for name in ("ideal_point", "worst_point", "nadir_point", "extreme_points"):
                shape = (m, m) if name == "extreme_points" else (m,)
                setattr(norm, name, _optional(arrays, f"nsga3.{name}", shape))
            algorithm.survival.opt = (_population(arrays, "nsga3.opt", problem)
                                      if "nsga3.opt.X" in arrays else None)
        elif kind == "moead":
            algorithm.ideal = _optional(arrays, "moead.ideal", (m,))
            if algorithm.ideal is None:
                raise KeyError("moead.ideal")
        algorithm._set_optimum()
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise CheckpointError(f"{path}: damaged checkpoint ({exc})") from None


def _int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"expected an integer, got {v!r}")
    return v


# ====================================================================== files
def save(path: Path, algorithm: Any, checkpoint: Checkpoint) -> None:
    """Write ``checkpoint`` and the state of ``algorithm`` to ``path`` atomically."""
    meta, arrays = algorithm_state(algorithm)
    record = {"format": FORMAT, "version": VERSION, "algorithm": meta,
              "generation": checkpoint.generation, "evaluations": checkpoint.evaluations,
              "failures": checkpoint.failures, "history": checkpoint.history,
              "identity": checkpoint.identity}
    text = json.dumps(record, sort_keys=True)
    buf = io.BytesIO()
    entries: dict[str, Any] = {"meta": np.frombuffer(text.encode("utf-8"), dtype=np.uint8),
                               **arrays}
    np.savez(buf, **entries)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def load(path: Path, identity: dict[str, Any] | None = None) -> Checkpoint:
    """Read a checkpoint; a one-line :class:`CheckpointError` for anything but a checkpoint
    written by :func:`save` for the same ``identity`` (when given)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size == 0:
            raise CheckpointError(f"{path}: empty checkpoint (the run was killed while it was "
                                  "created?): start again without --resume")
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            total = sum(i.file_size for i in infos)
            names = {i.filename for i in infos}
            if "meta.npy" not in names or total > MAX_BYTES or \
                    any(not n.endswith(".npy") or "/" in n for n in names):
                raise CheckpointError(f"{path}: not a pyidapbc checkpoint")
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except CheckpointError:
        raise
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint "
                              f"({exc.strerror or exc})") from None
    except (zipfile.BadZipFile, EOFError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: not a pyidapbc checkpoint or damaged ({exc})") from None
    if not all(isinstance(a, np.ndarray) for a in arrays.values()):  # raw bytes: not .npy
        raise CheckpointError(f"{path}: not a pyidapbc checkpoint (an entry is not an array)")
    raw = arrays.pop("meta")
    try:
        record = json.loads(raw.tobytes().decode("utf-8")) if raw.dtype == np.uint8 else None
    except (UnicodeDecodeError, ValueError):
        record = None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a pyidapbc checkpoint")
    if record.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {record.get('version')!r} "
                              f"(this pyidapbc reads {VERSION}): start again without --resume")
    for key, a in arrays.items():
        if a.dtype.kind not in "biuf":
            raise CheckpointError(f"{path}: damaged checkpoint ({key}: dtype {a.dtype})")
    try:
        history = record["history"]
        if not isinstance(history, list) or not all(isinstance(r, dict) for r in history):
            raise ValueError("history")
        ckpt = Checkpoint(_int(record["generation"]), history, _int(record["evaluations"]),
                          _int(record["failures"]), dict(record["identity"]),
                          dict(record["algorithm"]), arrays)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: damaged checkpoint ({exc})") from None
    if identity is not None and ckpt.identity != identity:
        raise CheckpointError(f"{path}: a checkpoint of a different study "
                              f"({describe_difference(ckpt.identity, identity)}): "
                              "run without --resume to start again")
    return ckpt


def generation(path: Path) -> int:
    """The generation of a checkpoint file, 0 if there is none or it is unreadable."""
    try:
        return load(path).generation
    except UserError:
        return 0


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out |= _flatten(v, f"{prefix}{k}.")
        return out
    return {prefix[:-1]: d}


def describe_difference(old: dict[str, Any], new: dict[str, Any], limit: int = 4) -> str:
    """The keys on which two identities differ, with their values: ``task.q_star 0.3 ->
    0.25``."""
    a, b = _flatten(old), _flatten(new)
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<unset>") != b.get(k, "<unset>"))
    parts = [f"{k} {_short(a.get(k, '<unset>'))} -> {_short(b.get(k, '<unset>'))}"
             for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"and {len(keys) - limit} more")
    return "; ".join(parts) or "unknown difference"


def _short(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text if len(text) <= 24 else text[:12] + "..."
