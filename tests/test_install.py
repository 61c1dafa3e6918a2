"""The package as a user gets it: a wheel built from the source alone, installed into a fresh venv,
its `evplanner` run from a folder outside the checkout with no PYTHONPATH. It flies, starts `up`
without a compose file (the dataflow table's) and flies on it, and reads the sample recording,
giving the same numbers as the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from evplanner.dataflow.graph import TABLE

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"
DATA_DIRS = ("pgnn/data", "tracking/data")
"""Package data read at run time (the velocity models, the latency calibration)."""


def _checkout_files(sub: str, pattern: str) -> set[str]:
    return {p.relative_to(REPO).as_posix() for p in (REPO / sub).rglob(pattern) if p.is_file() and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """`pip wheel` (offline) of a copy of the checkout's files as a clone has them: the build writes
    nothing into the checkout, and what the wheel holds is what pyproject.toml picks from them."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO, capture_output=True, check=True, timeout=60)
    for name in filter(None, listed.stdout.decode().split("\0")):
        if (REPO / name).is_file():  # not one deleted in the working tree
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, src / name)
    out = tmp / "dist"
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-index", "--no-build-isolation", "-w", str(out), "-q"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    (whl,) = out.glob("evplanner-*.whl")
    return whl


def test_the_wheel_holds_the_package_its_services_and_data_and_no_top_level_services(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {n.split("/")[0] for n in names} == {"evplanner", next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))}
    assert _checkout_files("evplanner", "*.py") <= names  # every module, evplanner/services/ among them
    assert {f"evplanner/services/{s.module}.py" for s in TABLE} <= names
    data = set().union(*(_checkout_files(f"evplanner/{d}", "*") for d in DATA_DIRS))
    assert len(data) >= 6 and data <= names, sorted(data - names)
    entry_points = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    assert "evplanner = evplanner.cli:main" in entry_points


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed (offline, no dependencies), then given this
    interpreter's site-packages for the dependencies (torch and the rest are too big to install
    again) by a .pth line: a plain path, so the checkout's editable-install hook there never runs."""
    root = tmp_path_factory.mktemp("venv") / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True, timeout=120)
    python = root / "bin" / "python"
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "-q", str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True, check=True)
    deps = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    Path(site.stdout.strip(), "zz-deps.pth").write_text("".join(f"{d}\n" for d in deps))
    return root


def _env(root: Path, **extra: str) -> dict[str, str]:
    """The user's environment: the fresh venv first on PATH, nothing pointing into the checkout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    return {**env, "PATH": f"{root / 'bin'}{os.pathsep}{env.get('PATH', '')}", "VIRTUAL_ENV": str(root), **extra}


def _evplanner(root: Path, cwd: Path, *args: str, env: dict | None = None, timeout: float = 300) -> dict:
    p = subprocess.run([str(root / "bin" / "evplanner"), *args], cwd=cwd, env=env or _env(root), capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, (args, p.stderr[-3000:])
    return json.loads(p.stdout)


def _in_checkout(capsys, *args: str) -> dict:
    from evplanner.cli import main

    capsys.readouterr()
    assert main(list(args)) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_installed_package_flies_runs_up_and_reads_recordings_outside_the_checkout(venv, tmp_path, capsys, monkeypatch):
    from evplanner.runtime.up import UpPipeline

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = ("import importlib.util, json, evplanner, evplanner.services.sim as sim; "
             "print(json.dumps({'evplanner': evplanner.__file__, 'sim': sim.__file__, 'services': importlib.util.find_spec('services') is not None}))")
    p = subprocess.run([str(venv / "bin" / "python"), "-c", probe], cwd=elsewhere, env=_env(venv), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    where = json.loads(p.stdout)
    assert Path(where["evplanner"]).is_relative_to(venv) and Path(where["sim"]).is_relative_to(venv), where
    assert not Path(where["evplanner"]).resolve().is_relative_to(REPO), where
    assert not where["services"], "a top-level `services` package is installed"

    reference = _in_checkout(capsys, "fly", "--json", "--in-process")  # the checkout's flight, the CLI's defaults (an oracle flight)
    flown = _evplanner(venv, elsewhere, "fly", "--json")  # over the bus, on threads, lockstep: the same flight
    assert flown["success"] and reference["success"]
    assert flown["energy_j"] == reference["energy_j"] > 0 and flown["flight_time_s"] == reference["flight_time_s"]

    monkeypatch.delenv("PYTHONPATH", raising=False)  # `up` and its services import the venv's evplanner, as a user's would
    up = UpPipeline(tmp_path / "up", run_id=f"inst{os.getpid()}", evplanner=[str(venv / "bin" / "evplanner")])
    assert not (up.workdir / "compose.yaml").exists()
    with up:  # no -f, no ./compose.yaml: the table's compose
        st = up.state()
        assert set(st["processes"]) == {s.name for s in TABLE if s.deployed}
        for s in TABLE:  # each service is the package's module, run outside the checkout with no PYTHONPATH
            if s.deployed:
                pid = st["processes"][s.name]["pid"]
                assert f"-m\0{s.main_module}\0".encode() in Path(f"/proc/{pid}/cmdline").read_bytes(), s.name
                assert not any(e.startswith(b"PYTHONPATH=") for e in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")), s.name
                assert not Path(os.readlink(f"/proc/{pid}/cwd")).is_relative_to(REPO), s.name
        attached = _evplanner(venv, elsewhere, "fly", "--json", "--connect", up.endpoint, "--run-id", up.run_id, env=_env(venv, **{
            k: v for k, v in up.env.items() if k.startswith("EVP")}))
    assert attached["success"] and attached["energy_j"] == reference["energy_j"]

    sample = elsewhere / SAMPLE.name
    shutil.copy(SAMPLE, sample)
    info = _evplanner(venv, elsewhere, "info", sample.name, "--json")
    assert info == _in_checkout(capsys, "info", str(sample), "--json") | {"path": sample.name}
    assert info["complete"] and info["messages"] > 0 and info["streams"]
    compared = _evplanner(venv, elsewhere, "compare", str(sample), "-o", "installed", "--json")
    ours = _in_checkout(capsys, "compare", str(sample), "-o", str(tmp_path / "checkout"), "--json")
    flights = {f: {r["tracker"] for r in compared["rows"] if r["flight"] == f} for f in {r["flight"] for r in compared["rows"]}}
    assert flights == {0: {"ev", "depth"}, 1: {"ev", "depth"}}  # the sample's two flights, each seen by both cameras
    flown = [r for r in compared["rows"] if r["tracker"] == r["flown"]]  # the other camera's row scores detections only
    assert sorted(r["flown"] for r in flown) == ["depth", "ev"] and all(r["success"] and r["energy_j"] > 0 for r in flown)
    assert all(r["detections"] > 0 and r["mean_iou"] > 0.5 for r in compared["rows"])
    assert json.dumps(compared["rows"], sort_keys=True) == json.dumps(ours["rows"], sort_keys=True)
    assert (elsewhere / "installed" / "compare.md").read_text() == (tmp_path / "checkout" / "compare.md").read_text()
