"""A service's warm-up pays for what its first flight would: a realtime flight's first ticks must
not load a compiled kernel (a cached numba overload is ~10 ms, a cold compile seconds)."""

import sys

from numba.core.dispatcher import Dispatcher

from evplanner.config import FlightConfig
from evplanner.dataflow.flight import fly_in_process
from evplanner.runtime.services import MODULES, SPECS


def _overloads() -> dict[str, int]:
    """Every numba kernel of the library and how many type signatures it has loaded (a kernel
    made by `evplanner.jit.njit` has its dispatcher once first called: none before)."""
    out = {}
    for m, mod in list(sys.modules.items()):
        if m.startswith("evplanner"):
            for k, v in vars(mod).items():
                if isinstance(v, Dispatcher):
                    out[f"{m}.{k}"] = len(v.signatures)
                elif hasattr(v, "__wrapped__") and hasattr(v, "dispatcher"):
                    out[f"{m}.{k}"] = 0 if v.dispatcher is None else len(v.dispatcher.signatures)
    return out


def test_after_the_services_warm_ups_an_ev_and_a_depth_flight_load_no_kernel():
    for module in MODULES:
        if module in ("sim", "tracker", "planner", "controller", "sensor"):
            spec = SPECS[module]
            kinds = {"tracker": ("ev", "depth"), "sensor": ("events", "depth")}.get(module)
            for s in ([spec.resolve(type("A", (), {"kind": k})()) for k in kinds] if kinds else [spec]):
                if s.prepare is not None:
                    s.prepare()
    before = _overloads()
    assert sum(n >= 1 for n in before.values()) >= 10, before  # (a kernel only ever called from another one has none of its own)
    for tracker in ("ev", "depth"):
        assert fly_in_process(FlightConfig(tracker=tracker, seed=3))[0].success
    after = _overloads()
    assert {k: (before.get(k), n) for k, n in after.items() if before.get(k) != n} == {}
