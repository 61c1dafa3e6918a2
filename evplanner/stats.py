"""One way to summarise a distribution (latencies, compute times): percentiles by name."""

from __future__ import annotations

import numpy as np


def percentiles(xs, qs=(50, 99), empty: float | None = None, key: str = "p{q}") -> dict[str, float | None]:
    """`{"p50": .., "p99": ..}` of `xs` (each `empty` when there is no sample)."""
    a = np.asarray(xs, dtype=float)
    return {key.format(q=q): (float(np.percentile(a, q)) if a.size else empty) for q in qs}
