"""SSP 1.0 packages: the plant + controller closed loop written for other tools, and read back.

:func:`write_ssp` writes ``SystemStructure.ssd`` and both FMUs under ``resources/``.  The SSD
carries everything a tool needs to run the closed loop alone (SSP 1.0, with the OSP annotation):

* components ``plant`` and ``controller``, wired by name (``plant.x -> controller.x`` for every
  controller input, ``controller.u -> plant.u`` for every controller output named like a plant
  input);
* one inline ParameterSet ``initial`` per component (Ecos applies only named sets): the plant
  parameters, the learned initial state bound to the plant's start parameters
  (:func:`pyidapbc.fmu.instance.start_parameters`: ``q_start`` for ``q(start = q_start)``), the
  plant input's start value ``u(x0)`` (the controller's output at ``x0``, so that a master
  that does not propagate connections at initialization still runs the first step with it),
  and on the controller its coefficients and inputs ``x0``;
* ``DefaultExperiment`` with start and stop time and the OSP annotation
  ``osp:FixedStepAlgorithm baseStepSize`` read by libcosim (without a step, libcosimpy 0.0.6
  ``CosimExecution.from_ssp_file`` crashes).

:func:`open_ssp` reads an SSP someone else may have written: the archive is checked like an
FMU (:mod:`pyidapbc.fmu.archive`), the SSD is refused if it has a document type declaration,
and each component FMU is checked by :func:`pyidapbc.fmu.description.read_description`.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from .errors import UserError
from .fmu import archive
from .fmu.description import MAX_XML_BYTES, read_description
from .fmu.instance import initial_values, state_start
from .scratch import scratch_dir

log = logging.getLogger(__name__)

SSD_NAME = "SystemStructure.ssd"
PARAMETER_SET = "initial"  # one name for all bindings: Ecos applies the sets named in init
PLANT_INSTANCE = "plant"
CONTROLLER_INSTANCE = "controller"
SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION = "com.opensimulationplatform"
_FMU_TYPE = "application/x-fmu-sharedlibrary"
_NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS}


def _q(prefix: str, tag: str) -> str:
    return f"{{{_NS[prefix]}}}{tag}"


# -- what the SSD binds --------------------------------------------------------------------------
@dataclass
class ClosedLoopStart:
    """The parameter bindings of the closed loop and how the learned state is bound."""

    plant: dict[str, float]
    controller: dict[str, float]
    x0_via: dict[str, str | None]  # state -> plant variable bound to x0 (None: not bound)
    input_start: dict[str, float]  # plant input -> u(x0), the controller's output at x0
    warnings: list[str] = field(default_factory=list)


def closed_loop_start(plant_fmu: Path, controller_fmu: Path, x0: Mapping[str, float],
                      plant_parameters: Mapping[str, float],
                      controller_parameters: Mapping[str, float]) -> ClosedLoopStart:
    """Bindings that start the closed loop at ``x0`` in any SSP tool.

    The state is bound through the plant's start parameters; where the plant has none (an FMU
    from another tool), the state's own start value is bound instead and a warning says that
    libcosim and the OSP tools skip it (they bind parameters and inputs only).
    """
    plant, ctrl = read_description(plant_fmu), read_description(controller_fmu)
    how = state_start(plant_fmu, x0, plant_parameters)
    plant_start = dict(plant_parameters) | how.start
    measured = [n for n in ctrl.inputs if plant.has(n)]
    at_x0 = initial_values(plant_fmu, list(dict.fromkeys(measured + list(x0))), plant_start)
    warnings = []
    for s, via in how.via.items():
        if via == s:
            warnings.append(f"{plant_fmu.name} has no parameter that sets the start of state "
                            f"{s!r}: the SSP binds {s!r} itself, which libcosim and the OSP tools "
                            "skip (they bind parameters and inputs only)")
        elif via is None and at_x0[s] != float(x0[s]):
            warnings.append(f"{plant_fmu.name} calculates the start of state {s!r} and no "
                            f"parameter sets it: x0[{s}] = {float(x0[s])!r} cannot be bound, "
                            f"tools start from the FMU's own value {at_x0[s]!r}")
        elif via is not None and at_x0[s] != float(x0[s]):
            raise UserError(f"{plant_fmu.name}: bound to x0, state {s!r} starts at "
                            f"{at_x0[s]!r}, not {float(x0[s])!r}")
    for w in warnings:
        log.warning("%s", w)
    ctrl_start = {n: at_x0[n] for n in measured} | dict(controller_parameters)
    drives = [n for n in ctrl.of("output") if n in plant.inputs]
    u0 = initial_values(controller_fmu, drives, ctrl_start)
    return ClosedLoopStart(plant_start | u0, ctrl_start, how.via, u0, warnings)


# -- writing ---------------------------------------------------------------------------------------
def _parameter_binding(parent: ET.Element, name: str, values: Mapping[str, float]) -> None:
    bindings = ET.SubElement(parent, _q("ssd", "ParameterBindings"))
    binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
    pv = ET.SubElement(binding, _q("ssd", "ParameterValues"))
    pset = ET.SubElement(pv, _q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(pset, _q("ssv", "Parameters"))
    for key, value in values.items():
        p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": key})
        ET.SubElement(p, _q("ssv", "Real"), {"value": repr(float(value))})


def _component(elements: ET.Element, name: str, source: str,
               connectors: list[tuple[str, str]], bindings: Mapping[str, float]) -> None:
    comp = ET.SubElement(elements, _q("ssd", "Component"),
                         {"name": name, "type": _FMU_TYPE, "source": source})
    conns = ET.SubElement(comp, _q("ssd", "Connectors"))
    for cname, kind in connectors:
        c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": cname, "kind": kind})
        ET.SubElement(c, _q("ssc", "Real"))
    if bindings:
        _parameter_binding(comp, PARAMETER_SET, bindings)


def _default_experiment(root: ET.Element, start_time: float, stop_time: float,
                        step: float) -> None:
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                       {"startTime": repr(float(start_time)), "stopTime": repr(float(stop_time))})
    notes = ET.SubElement(de, _q("ssd", "Annotations"))
    note = ET.SubElement(notes, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION})
    algorithm = ET.SubElement(note, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(step))})


def system_structure(plant_fmu: Path, controller_fmu: Path, start: ClosedLoopStart, *,
                     stop_time: float, step: float, name: str = "closed_loop") -> str:
    """``SystemStructure.ssd`` of the plant and the controller, connected by name: every
    controller input is a plant output of the same name, every controller output named like
    a plant input drives it."""
    if not (math.isfinite(step) and step > 0 and math.isfinite(stop_time) and stop_time > 0):
        raise UserError(f"SSP: stop time {stop_time!r} and step {step!r} must be positive")
    plant, ctrl = read_description(plant_fmu), read_description(controller_fmu)
    c_in, c_out = list(ctrl.inputs), list(ctrl.of("output"))
    missing = [n for n in c_in if not (plant.has(n) and plant.variable(n).causality == "output")]
    if missing:
        raise UserError(f"{plant_fmu.name}: no output {missing[0]!r} for the controller input")
    drives = [n for n in c_out if n in plant.inputs]
    for prefix, ns in _NS.items():
        ET.register_namespace(prefix, ns)
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": name, "generationTool": "pyidapbc"})
    system = ET.SubElement(root, _q("ssd", "System"),
                           {"name": name, "description": "plant under learned IDA-PBC feedback"})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    _component(elements, PLANT_INSTANCE, f"resources/{plant_fmu.name}",
               [(n, "output") for n in c_in] + [(n, "input") for n in drives], start.plant)
    _component(elements, CONTROLLER_INSTANCE, f"resources/{controller_fmu.name}",
               [(n, "input") for n in c_in] + [(n, "output") for n in c_out], start.controller)
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    wires = [(PLANT_INSTANCE, CONTROLLER_INSTANCE, n) for n in c_in]
    wires += [(CONTROLLER_INSTANCE, PLANT_INSTANCE, n) for n in drives]
    for a, b, n in wires:
        ET.SubElement(connections, _q("ssd", "Connection"),
                      {"startElement": a, "startConnector": n, "endElement": b,
                       "endConnector": n})
    _default_experiment(root, 0.0, stop_time, step)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") \
        + "\n"


def validate_ssd(text: str) -> None:
    """Validate SSD text against the SSP 1.0 schema shipped with fmpy (UserError if not)."""
    from importlib import resources

    from lxml import etree

    schema_dir = resources.files("fmpy").joinpath("ssp", "schema")
    schema = etree.XMLSchema(file=str(schema_dir.joinpath("SystemStructureDescription.xsd")))
    doc = _parse_xml(text.encode("utf-8"), SSD_NAME)
    if not schema.validate(doc):
        raise UserError(f"{SSD_NAME} does not validate: "
                        + "; ".join(str(e.message) for e in schema.error_log))


def write_ssp(target: Path, plant_fmu: Path, controller_fmu: Path, start: ClosedLoopStart, *,
              stop_time: float, step: float) -> Path:
    """Write the SSP archive ``target`` (``SystemStructure.ssd`` + ``resources/*.fmu``)."""
    ssd = system_structure(plant_fmu, controller_fmu, start, stop_time=stop_time, step=step)
    validate_ssd(ssd)
    tmp = target.with_name(target.name + ".part")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SSD_NAME, ssd)
        zf.write(plant_fmu, f"resources/{plant_fmu.name}")
        zf.write(controller_fmu, f"resources/{controller_fmu.name}")
    tmp.replace(target)
    return target


# -- reading ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SspComponent:
    """One FMU component of an SSD."""

    name: str
    source: str
    fmu: Path  # the extracted FMU (valid inside :func:`open_ssp`)
    connectors: dict[str, str]  # name -> kind
    parameter_sets: dict[str, dict[str, float]]  # inline sets, in document order


@dataclass(frozen=True)
class SspPackage:
    """What an SSP says: components, connections and the default experiment."""

    path: Path
    name: str
    components: dict[str, SspComponent]
    connections: list[tuple[str, str, str, str]]  # start element, connector, end element, ...
    start_time: float | None
    stop_time: float | None
    step: float | None  # the OSP FixedStepAlgorithm baseStepSize

    @property
    def parameter_set_names(self) -> list[str]:
        names = (n for c in self.components.values() for n in c.parameter_sets)
        return list(dict.fromkeys(names))


def _parse_xml(data: bytes, what: str) -> Any:
    """An lxml root element; no DTD, no entities, no network (the SSP is untrusted input)."""
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, load_dtd=False, no_network=True,
                             huge_tree=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        raise UserError(f"{what}: not well-formed XML ({exc})") from None
    info = root.getroottree().docinfo
    if info.doctype or info.internalDTD is not None:
        raise UserError(f"{what}: has a document type declaration (entities are not accepted)")
    return root


def _float_attr(elem: Any, key: str, what: str) -> float | None:
    text = elem.get(key) if elem is not None else None
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{what}: {key}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"{what}: {key}={text!r} is not finite")
    return value


def _parameter_sets(comp: Any, what: str) -> dict[str, dict[str, float]]:
    sets: dict[str, dict[str, float]] = {}
    for binding in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", _NS):
        if binding.get("source"):
            raise UserError(f"{what}: external parameter bindings (source="
                            f"{binding.get('source')!r}) are not supported; inline them")
        for pset in binding.iterfind("ssd:ParameterValues/ssv:ParameterSet", _NS):
            values = sets.setdefault(pset.get("name", ""), {})
            for p in pset.iterfind("ssv:Parameters/ssv:Parameter", _NS):
                real = p.find("ssv:Real", _NS)
                if real is None:
                    raise UserError(f"{what}: parameter {p.get('name')!r} is not Real "
                                    "(only Real bindings are supported)")
                value = _float_attr(real, "value", what)
                if value is None:
                    raise UserError(f"{what}: parameter {p.get('name')!r} has no value")
                values[p.get("name", "")] = value
    return sets


def _source_member(ssp: Path, source: str | None, names: set[str], what: str) -> str:
    if not source:
        raise UserError(f"{what}: no source")
    pure = PurePosixPath(source.removeprefix("./"))
    if pure.is_absolute() or ".." in pure.parts or ":" in source:
        raise UserError(f"{what}: source {source!r} is not a file inside the SSP")
    if str(pure) not in names:
        raise UserError(f"{what}: {source!r} is not in {ssp.name}")
    return str(pure)


def _extract_member(ssp: Path, zf: zipfile.ZipFile, name: str, dest: Path) -> None:
    limit, written = archive.max_bytes(), 0
    with zf.open(name) as src, open(dest, "wb") as out:
        while block := src.read(1 << 20):
            written += len(block)
            if written > limit:
                raise archive.ArchiveError(f"{ssp}: {name} unpacks to more than {limit} bytes")
            out.write(block)


def _check_archive(ssp: Path, zf: zipfile.ZipFile) -> set[str]:
    infos = zf.infolist()
    if len(infos) > archive.MAX_ENTRIES:
        raise archive.ArchiveError(f"{ssp}: {len(infos)} entries in the archive")
    total, names = 0, set()
    for info in infos:
        names.add(str(archive.safe_member_name(ssp, info)))
        total += info.file_size
        if total > archive.max_bytes():
            raise archive.ArchiveError(f"{ssp}: the archive unpacks to more than "
                                       f"{archive.max_bytes()} bytes")
    if SSD_NAME not in names:
        raise UserError(f"{ssp}: not an SSP (no {SSD_NAME} in the archive)")
    if zf.getinfo(SSD_NAME).file_size > MAX_XML_BYTES:
        raise UserError(f"{ssp}: {SSD_NAME} is larger than {MAX_XML_BYTES} bytes")
    return names


def _experiment(root: Any, what: str) -> tuple[float | None, float | None, float | None]:
    de = root.find("ssd:DefaultExperiment", _NS)
    step = None
    if de is not None:
        for note in de.iterfind("ssd:Annotations/ssc:Annotation", _NS):
            if note.get("type") == OSP_ANNOTATION:
                fixed = note.find("osp:Algorithm/osp:FixedStepAlgorithm", _NS)
                step = _float_attr(fixed, "baseStepSize", what)
    return _float_attr(de, "startTime", what), _float_attr(de, "stopTime", what), step


@contextmanager
def open_ssp(path: str | Path) -> Iterator[SspPackage]:
    """The checked contents of an SSP; its component FMUs are extracted into a temporary
    folder that exists while the context is open."""
    ssp = Path(path)
    if not ssp.is_file():
        raise UserError(f"{ssp}: no such SSP file")
    try:
        zf = zipfile.ZipFile(ssp)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"{ssp}: not an SSP (not a zip archive: {exc})") from None
    with zf, scratch_dir("ssp") as tmp:
        names = _check_archive(ssp, zf)
        root = _parse_xml(zf.read(SSD_NAME), f"{ssp}: {SSD_NAME}")
        if root.tag != _q("ssd", "SystemStructureDescription"):
            raise UserError(f"{ssp}: {SSD_NAME} is not an SSP 1.0 system structure")
        system = root.find("ssd:System", _NS)
        if system is None:
            raise UserError(f"{ssp}: {SSD_NAME} has no System")
        components: dict[str, SspComponent] = {}
        for k, comp in enumerate(system.iterfind("ssd:Elements/*", _NS)):
            name = comp.get("name", "")
            what = f"{ssp}: component {name!r}"
            kind = comp.get("type", _FMU_TYPE)
            if comp.tag != _q("ssd", "Component") or kind != _FMU_TYPE:
                raise UserError(f"{what}: only FMU components are supported (no sub-systems)")
            if not name or name in components:
                raise UserError(f"{what}: missing or duplicate component name")
            member = _source_member(ssp, comp.get("source"), names, what)
            fmu = Path(tmp) / f"{k}-{PurePosixPath(member).name}"
            _extract_member(ssp, zf, member, fmu)
            read_description(fmu)  # the FMU checks (archive, XML, FMI 2.0)
            connectors = {c.get("name", ""): c.get("kind", "")
                          for c in comp.iterfind("ssd:Connectors/ssd:Connector", _NS)}
            components[name] = SspComponent(name, comp.get("source", ""), fmu, connectors,
                                             _parameter_sets(comp, what))
        connections = []
        for c in system.iterfind("ssd:Connections/ssd:Connection", _NS):
            ends = tuple(c.get(k) for k in ("startElement", "startConnector", "endElement",
                                            "endConnector"))
            if ends[0] not in components or ends[2] not in components:
                raise UserError(f"{ssp}: connection {ends}: only connections between "
                                "components are supported")
            for element, connector in (ends[:2], ends[2:]):
                if connector not in components[element].connectors:
                    raise UserError(f"{ssp}: connection {ends}: component {element!r} has no "
                                    f"connector {connector!r}")
            connections.append(ends)
        start_time, stop_time, step = _experiment(root, f"{ssp}: DefaultExperiment")
        yield SspPackage(ssp.resolve(), root.get("name", ""), components, connections,
                         start_time, stop_time, step)
