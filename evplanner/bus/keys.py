"""Key layout: one prefix, one namespace per run, so several runs can share a router.

`evp/<run>/sim/state`, `evp/<run>/control/rotors`, ... (suffixes in `evplanner.streams.STREAMS`);
liveliness tokens at `evp/<run>/alive/<service>`.
"""

from __future__ import annotations

import re

from evplanner.errors import ConfigError

PREFIX = "evp"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_run_id(run_id: str) -> str:
    if not _RUN_ID.match(run_id):
        raise ConfigError(f"run id {run_id!r} must be 1-64 characters of letters, digits, '_', '.', '-'")
    return run_id


def run_prefix(run_id: str) -> str:
    return f"{PREFIX}/{check_run_id(run_id)}"


def key(run_id: str, suffix: str) -> str:
    return f"{run_prefix(run_id)}/{suffix}"


def alive_key(run_id: str, service: str) -> str:
    return key(run_id, f"alive/{service}")


def suffix_of(run_id: str, full_key: str) -> str:
    prefix = run_prefix(run_id) + "/"
    return full_key[len(prefix):] if full_key.startswith(prefix) else full_key
