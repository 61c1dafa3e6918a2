"""Small helpers the process-level tests share."""

from pathlib import Path


def pids_of_run(run: str) -> list[int]:
    """Every process whose command line names `--run RUN` (to find orphans and clean up)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if f"--run {run}" in cmd:
                pids.append(int(d.name))
    return pids
