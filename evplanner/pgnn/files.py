"""Where the shipped dataset and models live (in the package, so a fresh checkout flies without training)."""

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
DATASET = DATA / "energy_sweep.json"
PGNN = DATA / "pgnn"
ANN = DATA / "ann"
