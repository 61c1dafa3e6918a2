"""Services: one thin module per dataflow node, each a `ServiceSpec` (streams + serve loop) over a
library core. Run one with `python -m services.<name> --run RUN --connect tcp/HOST:PORT`.
"""

from __future__ import annotations

import importlib

from evplanner.nodes.graph import TABLE


class _Registry(dict):
    """name -> ServiceSpec, imported on first use (so importing `services` stays cheap)."""

    NAMES = tuple(dict.fromkeys(s.module for s in TABLE if s.module != "router"))

    def __missing__(self, name: str):
        if name not in self.NAMES:
            raise KeyError(name)
        spec = importlib.import_module(f"services.{name}").SPEC
        self[name] = spec
        return spec


SERVICES = _Registry()
