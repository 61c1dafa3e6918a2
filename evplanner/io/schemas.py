"""JSON Schemas of the messages, generated from `evplanner.messages` into a folder (the checked-in
`schemas/` of a checkout, written and checked from its root)."""

from __future__ import annotations

import json
from pathlib import Path

from evplanner.messages import MESSAGE_TYPES, SCHEMA_VERSION, json_schema
from evplanner.streams import STREAMS
from evplanner.safepath import atomic_output

DEFAULT_DIR = Path("schemas")
"""The folder `evplanner schemas` writes and checks when given none: the current folder's `schemas/`."""


def generated() -> dict[str, str]:
    """File name -> content for every message type, plus an index of streams."""
    files = {f"{t.__name__}.json": json.dumps(json_schema(t), indent=2, sort_keys=True) + "\n" for t in MESSAGE_TYPES}
    index = {"schema_version": SCHEMA_VERSION, "streams": {k: t.__name__ for k, t in STREAMS.items()}}
    files["streams.json"] = json.dumps(index, indent=2, sort_keys=True) + "\n"
    return files


def write(folder: Path = DEFAULT_DIR) -> list[str]:
    files = generated()
    for name, text in files.items():
        with atomic_output(folder / name) as tmp:
            tmp.write_text(text)
    return sorted(files)


def drift(folder: Path = DEFAULT_DIR) -> list[str]:
    """Names of files that are missing, stale or unexpected in `folder`."""
    want = generated()
    have = {p.name: p.read_text() for p in folder.glob("*.json")}
    return sorted({n for n in want if have.get(n) != want[n]} | (set(have) - set(want)))
