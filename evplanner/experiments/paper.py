"""The paper's reported figures (`../shared/reference/facts.md`), beside which results are shown."""

from __future__ import annotations

PAPER_SUCCESS: dict[str, tuple[float, float]] = {
    "d2/row0": (0.8, 1.0), "d2/row1": (0.7, 0.8), "d2/row2": (0.7, 0.8),
    "d3/row0": (1.0, 1.0), "d3/row1": (0.9, 0.9), "d3/row2": (0.8, 0.9),
    "d4/row0": (1.0, 1.0), "d4/row1": (0.9, 1.0), "d4/row2": (0.8, 0.9),
    "d5/row0": (0.9, 0.9), "d5/row1": (0.8, 0.9), "d5/row2": (0.7, 0.8),
    "d6/row0": (0.7, 0.7), "d6/row1": (0.6, 0.7), "d6/row2": (0.5, 0.6),
}
"""Table "Success Rates", 10 flights a cell: (Depth-Planner, EV-Planner)."""

PAPER_ENERGY_RATIO = 2.6
"""Depth-Planner / EV-Planner actuation energy (25 flights x 10 runs)."""
PAPER_ABLATION_RATIO = 2.85
"""Depth + plain ANN / EV-Planner (SNN + PgNN)."""
PAPER_EXTRA_PERCEPTION_S = 2.0
"""How much longer the Depth-Planner perceives ("about 248 J at 124 W")."""
PAPER_HOVER_POWER_W = 124.0
