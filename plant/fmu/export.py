"""``duallane fmu export --out duallane_engine.fmu``: the project's engine as an FMU.

The FMU is an FMI 2.0 co-simulation FMU built by pythonfmu's builder around
:class:`plant.fmu_slave.DuallaneEngine` (the engine of plant/engine, its health multipliers
and ambient as inputs). Like every pythonfmu FMU it runs Python: the machine that loads it
needs a Python that can import this package (``pip install duallane``). The other direction,
an FMU as the rig's plant, is ``duallane run --plant-fmu`` (plant/fmu/).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from bus.errors import UserError

INSTALL_HINT = "duallane fmu export needs pythonfmu: pip install 'duallane[fmi]'"
MODULE = "duallane_engine"  # the slave module's name inside the FMU


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND", required=True)
    p = sub.add_parser("export", help="write the engine as an FMI 2.0 co-simulation FMU",
                       description="write the engine as an FMI 2.0 co-simulation FMU "
                       "(pythonfmu; the target needs a Python with duallane installed)")
    p.add_argument("--out", default="duallane_engine.fmu", metavar="FILE.fmu",
                   help="the FMU to write (default duallane_engine.fmu)")
    p.add_argument("--validate", action="store_true",
                   help="also check it with fmpy.validation (needs fmpy)")


def export_fmu(out: str | Path) -> Path:
    """Build the engine FMU at ``out`` (a ``.fmu`` path); returns it."""
    try:
        from pythonfmu.builder import FmuBuilder
    except ModuleNotFoundError:
        raise UserError(INSTALL_HINT) from None
    import plant.fmu_slave as slave

    dest = Path(out)
    if dest.suffix != ".fmu":
        raise UserError(f"--out {out}: expected a file name ending in .fmu")
    if dest.is_dir():
        raise UserError(f"--out {out}: a directory; expected a file name ending in .fmu")
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create its folder ({exc.strerror})") from None
    with tempfile.TemporaryDirectory(prefix="duallane_fmu_") as tmp:
        # The builder imports the script from its folder (put on sys.path): a folder of
        # its own, so nothing else there shadows a module of the rig.
        script = Path(tmp) / f"{MODULE}.py"
        shutil.copyfile(slave.__file__, script)
        try:
            built = FmuBuilder.build_FMU(script, dest=dest)
        finally:
            if tmp in sys.path:
                sys.path.remove(tmp)
            sys.modules.pop(MODULE, None)
    return Path(built)


def validate(path: Path) -> list[str]:
    """fmpy.validation's problems with the FMU (empty: none)."""
    try:
        from fmpy.validation import validate_fmu
    except ModuleNotFoundError:
        raise UserError("--validate needs fmpy: pip install 'duallane[fmi]'") from None
    return list(validate_fmu(str(path)))


def main(args: argparse.Namespace) -> int:
    path = export_fmu(args.out)
    print(f"duallane fmu export: {path} (FMI 2.0 co-simulation; needs a Python with "
          "duallane installed where it runs)")
    if args.validate:
        problems = validate(path)
        print(f"fmpy.validation: {len(problems)} problems")
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        return 1 if problems else 0
    return 0
