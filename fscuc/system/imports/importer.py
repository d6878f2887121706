"""Import grid files as a case file: check the files, read them by their extension, fit the
network to the case format, fill the rest from the defaults, write the case."""
from __future__ import annotations

from pathlib import Path

from fscuc.errors import FscucError
from fscuc.system.imports.andes_files import read_andes
from fscuc.system.imports.complete import Completed, complete
from fscuc.system.imports.grid import Grid
from fscuc.system.imports.matpower import read_matpower
from fscuc.system.imports.network import fit_network
from fscuc.system.imports.writer import check_output, render, write_case
from fscuc.types import System

#: Extensions of a grid file and the one optional addition (PSS/E dynamic data).
GRID_FORMATS = {".raw": "PSS/E RAW", ".m": "MATPOWER", ".xlsx": "ANDES workbook"}
ADD_FORMATS = {".dyr": "PSS/E DYR (with a .raw)"}
ALLOWED = ("one grid file (.raw, .m or .xlsx), and with a .raw optionally one .dyr")


def check_files(files: list[str]) -> tuple[Path, Path | None]:
    """(grid file, dyr or None), or a FscucError naming the file and what is allowed."""
    paths = [Path(f) for f in files]
    for path in paths:
        ext = path.suffix.lower()
        if ext not in GRID_FORMATS and ext not in ADD_FORMATS:
            raise FscucError(f"{path}: unknown format {ext or '(no extension)'!r}; "
                             f"allowed: {ALLOWED}")
        if not path.is_file():
            raise FscucError(f"{path}: no such file")
    grids = [p for p in paths if p.suffix.lower() in GRID_FORMATS]
    dyrs = [p for p in paths if p.suffix.lower() in ADD_FORMATS]
    if not grids:
        raise FscucError(f"{dyrs[0]}: a .dyr needs its .raw; allowed: {ALLOWED}")
    if len(grids) > 1 or len(dyrs) > 1:
        extra = grids[1] if len(grids) > 1 else dyrs[1]
        raise FscucError(f"{extra}: one file too many; allowed: {ALLOWED}")
    if dyrs and grids[0].suffix.lower() != ".raw":
        raise FscucError(f"{dyrs[0]}: a .dyr goes with a .raw, not a "
                         f"{grids[0].suffix} file; allowed: {ALLOWED}")
    return grids[0], (dyrs[0] if dyrs else None)


def read_grid(primary: Path, dyr: Path | None) -> Grid:
    if primary.suffix.lower() == ".m":
        return read_matpower(primary)
    return read_andes(primary, dyr)


def import_case(files: list[str], out: str | Path, force: bool = False,
                name: str | None = None) -> tuple[System, Completed]:
    """Read ``files``, write the case to ``out``; return the loaded System and the import."""
    primary, dyr = check_files(files)
    out = Path(out)
    check_output(out, force)  # before the slow read (write_case checks again)
    grid = read_grid(primary, dyr)
    fit_network(grid, str(primary))
    done = complete(grid)
    if not done.units:
        raise FscucError(f"{primary}: no synchronous generator to make a unit of")
    text = render(done, name or grid.name)
    return write_case(text, out, force, str(primary)), done
