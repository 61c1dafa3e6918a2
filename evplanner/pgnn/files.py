"""Where the shipped dataset and models live (in the package, so a fresh checkout flies without
training), and where new ones go: under recordings/, since every flight reads the shipped ones."""

import os
from pathlib import Path

from evplanner.errors import ConfigError

DATA = Path(__file__).resolve().parent / "data"
DATASET = DATA / "energy_sweep.json"
PGNN = DATA / "pgnn"
ANN = DATA / "ann"

OUT = Path("recordings") / "pgnn"
OUT_DATASET = OUT / "energy_sweep.json"
OUT_PGNN = OUT / "pgnn"
OUT_ANN = OUT / "ann"


def destination(output: str | None, default: Path, shipped: Path, replace_shipped: bool) -> Path:
    """`output`, else `default`; the shipped file only on request, never by a path that happens to
    point into the package."""
    if replace_shipped:
        if output:
            raise ConfigError("give either --output or --replace-shipped, not both")
        return shipped
    path = Path(output) if output else default
    if Path(os.path.realpath(path)).is_relative_to(DATA):
        raise ConfigError(f"{path} is shipped data ({DATA}): pass --replace-shipped to replace it")
    return path
