"""One rule for every command that writes a file: never over its own input, never over an existing
file unless asked (`--force`), never a half file.

A crash (or Ctrl-C) mid-write must leave either the old file or nothing under the final name, so
writers fill a hidden temporary file in the same folder (same file system: the rename is atomic)
and rename it into place only once it is complete.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from evplanner.errors import ConfigError


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True if writing `a` would change `b`: the same path after links, or a hard link of it."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def check_not_input(output: str | os.PathLike, *inputs: str | os.PathLike) -> None:
    """Refuse an output that is one of the inputs: the writer would destroy what it reads."""
    for inp in inputs:
        if same_file(output, inp):
            raise ConfigError(f"refusing to write over the input {inp} (not even with --force)")


def check_output(output: str | os.PathLike, *inputs: str | os.PathLike, force: bool = False) -> None:
    """The overwrite rule, checked before any work: refuse an output that is one of the inputs
    (even with `force`: the writer would destroy what it reads), and an existing one unless
    `force`. A dangling link counts as existing: writing would create its target."""
    check_not_input(output, *inputs)
    p = Path(output)
    if not force and (p.exists() or p.is_symlink()):
        raise ConfigError(f"{output} exists: pass --force to overwrite it")


def check_outputs(outputs, *inputs: str | os.PathLike, force: bool = False) -> None:
    """`check_output` for each of `outputs` (None entries skipped), and no two of them one file (the
    second writer would destroy the first one's work). `outputs` is a list of paths, or a dict of
    them by the option that names each, for the message."""
    named = outputs.items() if isinstance(outputs, dict) else ((str(o), o) for o in outputs)
    given = [(name, path) for name, path in named if path is not None]
    for i, (name, path) in enumerate(given):
        check_output(path, *inputs, force=force)
        for other, earlier in given[:i]:
            if same_file(path, earlier):
                raise ConfigError(f"{other} and {name} are the same file {path}: give each its own")


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it replaces `path`, on any exception it
    is removed. The temporary name ends with `path`'s suffix, since matplotlib picks the format
    and numpy's savez the extension from it. A symlink is written through (its target replaced),
    and an existing file keeps its permission bits."""
    final = Path(os.path.realpath(path))
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.{os.getpid()}.{secrets.token_hex(3)}.tmp{final.suffix}")
    try:
        yield tmp
        if final.exists():
            shutil.copymode(final, tmp)
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
