"""An FMU checked against its map before anything starts (:func:`open_fmu_plant`): a
co-simulation FMU with a binary for this platform, every mapped variable present, of type
Real, of the right causality and of a unit the map converts; the result is a
:class:`plant.fmu.engine.FmuPlant`, what a plant node needs to build its engine."""

from __future__ import annotations

import zipfile
from pathlib import Path

from bus.errors import UserError
from plant.engine import OUTPUT_INDEX
from plant.fmu.engine import FmuPlant, _fmpy
from plant.fmu.map import Conversion, load_fmu_map, resolve


def open_fmu_plant(fmu_path: str | Path, map_path: str | Path) -> FmuPlant:
    """Check ``fmu_path`` against the map at ``map_path``: a co-simulation FMU with a binary
    for this platform, every mapped variable present, of type Real, of the right causality and
    of a unit the map converts. Any failure is one :class:`UserError` line."""
    fmpy = _fmpy()
    from fmpy.model_description import read_model_description

    fmu = str(fmu_path)
    fmap = load_fmu_map(map_path)
    if not Path(fmu).is_file():
        raise UserError(f"--plant-fmu {fmu}: no such file")
    if not zipfile.is_zipfile(fmu):
        raise UserError(f"{fmu}: not an FMU (expected a zip archive with a "
                        "modelDescription.xml)")
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    if "modelDescription.xml" not in names:
        raise UserError(f"{fmu}: not an FMU (no modelDescription.xml in the archive)")
    try:
        md = read_model_description(fmu, validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions and lxml/XML errors
        raise UserError(f"{fmu}: modelDescription.xml: cannot read it ({exc})".splitlines()[0]
                        ) from None
    if md.coSimulation is None:
        raise UserError(f"{fmu}: model exchange only; expected an FMU for co-simulation "
                        "(a CoSimulation element in modelDescription.xml)")
    if md.fmiVersion != "2.0":
        raise UserError(f"{fmu}: FMI {md.fmiVersion}; expected an FMI 2.0 co-simulation FMU")
    platforms = [p for p in fmpy.supported_platforms(fmu) if p != "c-code"]
    if fmpy.platform not in platforms:
        raise UserError(f"{fmu}: no binary for this platform; expected "
                        f"binaries/{fmpy.platform}/{md.coSimulation.modelIdentifier}"
                        f"{fmpy.sharedLibraryExtension} (the FMU has "
                        f"{', '.join(platforms) or 'none'})")
    variables = {v.name: v for v in md.modelVariables}
    wanted = {"inputs": ("input", "parameter"), "outputs": ("output", "local"),
              "health": ("input", "parameter")}
    resolved: dict[str, tuple[Conversion, ...]] = {}
    for section in ("inputs", "outputs", "health"):
        convs = []
        for entry in getattr(fmap, section):
            v = variables.get(entry.name)
            if v is None:
                raise UserError(f"{fmu}: no variable '{entry.name}' (named by {fmap.path} "
                                f"{entry.field}); expected a Real "
                                f"{'/'.join(wanted[section])} of that name")
            if v.type != "Real":
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): type "
                                f"{v.type}; expected Real")
            if v.causality not in wanted[section]:
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): causality "
                                f"{v.causality}; expected {' or '.join(wanted[section])}")
            if v.causality == "parameter" and v.variability != "tunable":
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): a "
                                f"{v.variability} parameter; expected an input or a tunable "
                                "parameter (it changes during a run)")
            declared = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
            convs.append(resolve(entry, fmu, declared, int(v.valueReference)))
        resolved[section] = tuple(convs)
    outputs = tuple(sorted(resolved["outputs"], key=lambda c: OUTPUT_INDEX[c.quantity]))
    return FmuPlant(fmu_path=str(Path(fmu).resolve()), map_path=str(Path(fmap.path).resolve()),
                    guid=md.guid,
                    model_identifier=md.coSimulation.modelIdentifier,
                    rated_power_w=fmap.rated_power_w,
                    wf_full_load_kgps=fmap.wf_full_load_kgps, inputs=resolved["inputs"],
                    outputs=outputs, health=resolved["health"])
