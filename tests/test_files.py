"""Trust in what the commands write: never over their input, never half a file, never the shipped
data by default, and a clear refusal of files that are not recordings."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import cli

RERUN = Path(sys.executable).parent / "rerun"


def run(*args, cwd=None):
    return cli(*args, cwd=cwd)


def one_line_error(p, *needles):
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A real recording of one flight over the Zenoh services."""
    path = tmp_path_factory.mktemp("flown") / "flight.mcap"
    p = run("fly", "--depth", "3", "--record", str(path), "--json", cwd=path.parent)
    assert p.returncode == 0, p.stderr
    return path


@pytest.fixture
def recording(flown, tmp_path):
    """A private copy, so a test that destroys it cannot spoil the next one."""
    return Path(shutil.copy(flown, tmp_path / "flight.mcap"))


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.mark.parametrize("command", ["recover", "convert"])
@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
def test_writing_over_the_input_is_refused_and_the_input_kept(recording, tmp_path, command, how):
    before = recording.read_bytes()
    out = {"same path": recording, "symlink": tmp_path / "link.out", "hard link": tmp_path / "hard.out"}[how]
    if how == "symlink":
        out.symlink_to(recording)
    elif how == "hard link":
        os.link(recording, out)
    p = run(command, str(recording), "-o", str(out))
    one_line_error(p, "refusing to write over the input", str(recording))
    assert p.stdout == ""
    assert recording.read_bytes() == before
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("content", [b"", b"hello, not a recording\n", b"\x89MCAP"], ids=["empty", "text", "short magic"])
@pytest.mark.parametrize("command", ["info", "recover", "convert"])
def test_a_file_that_is_not_an_mcap_is_named_as_such(tmp_path, command, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    out = tmp_path / "o.x"
    p = run(command, str(bad), *([] if command == "info" else ["-o", str(out)]))
    one_line_error(p, f"{bad}: not an MCAP file")
    assert p.stdout == "" and sorted(f.name for f in tmp_path.iterdir()) == ["bad.mcap"]


def test_read_messages_refuses_a_non_mcap(tmp_path):
    from evplanner.errors import EvplannerError
    from evplanner.io.recording import read_messages

    bad = tmp_path / "notes.txt"
    bad.write_text("x" * 100)
    with pytest.raises(EvplannerError, match="not an MCAP file"):
        list(read_messages(bad, tolerate_truncation=True))


def test_a_truncated_recording_is_still_incomplete_and_recoverable(recording, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    p = run("info", str(cut), "--json")
    assert p.returncode == 0, p.stderr
    broken = json.loads(p.stdout)
    assert not broken["complete"] and broken["messages"] > 100
    fixed = tmp_path / "fixed.mcap"
    p = run("recover", str(cut), "-o", str(fixed))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"recovered {broken['messages']} messages into {fixed}"
    good = json.loads(run("info", str(fixed), "--json").stdout)
    assert good["complete"] and good["messages"] == broken["messages"]


def test_recover_creates_the_output_folder(recording, tmp_path):
    fixed = tmp_path / "new" / "dir" / "fixed.mcap"
    p = run("recover", str(recording), "-o", str(fixed))
    assert p.returncode == 0, p.stderr
    n = json.loads(run("info", str(recording), "--json").stdout)["messages"]
    assert n > 1000 and p.stdout.strip() == f"recovered {n} messages into {fixed}"
    good = json.loads(run("info", str(fixed), "--json").stdout)
    assert good["complete"] and good["messages"] == n
    assert leftovers(fixed.parent) == []


def test_convert_writes_a_complete_rrd(recording, tmp_path):
    rrd = tmp_path / "deep" / "flight.rrd"
    p = run("convert", str(recording), "-o", str(rrd))
    assert p.returncode == 0, p.stderr
    n = json.loads(run("info", str(recording), "--json").stdout)["messages"]
    assert p.stdout.strip() == f"converted {n} messages into {rrd}"
    assert rrd.read_bytes()[:4] == b"RRF2"
    v = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stderr
    assert leftovers(rrd.parent) == []


def test_a_crash_mid_recover_keeps_the_previous_output(recording, tmp_path, monkeypatch):
    from mcap.writer import Writer

    from evplanner.io.recording import recover

    out = tmp_path / "fixed.mcap"
    out.write_bytes(b"the previous output")
    real = Writer.add_message
    calls = []

    def dies_after_100(self, *a, **k):
        calls.append(1)
        if len(calls) > 100:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(Writer, "add_message", dies_after_100)
    with pytest.raises(KeyboardInterrupt):
        recover(recording, out)
    assert out.read_bytes() == b"the previous output"
    assert leftovers(tmp_path) == []


def test_a_crash_mid_convert_keeps_the_previous_output(recording, tmp_path, monkeypatch):
    from evplanner.io import viewer

    out = tmp_path / "flight.rrd"
    out.write_bytes(b"the previous rrd")
    real = viewer.RerunMirror.on_message
    calls = []

    def dies_after_50(self, msg):
        calls.append(1)
        if len(calls) > 50:
            raise RuntimeError("simulated crash")
        return real(self, msg)

    monkeypatch.setattr(viewer.RerunMirror, "on_message", dies_after_50)
    with pytest.raises(RuntimeError, match="simulated crash"):
        viewer.mcap_to_rrd(str(recording), str(out))
    assert out.read_bytes() == b"the previous rrd"
    assert leftovers(tmp_path) == []


def test_a_crash_mid_plot_keeps_the_previous_png(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from evplanner.experiments.plots import plot_tracking

    png = tmp_path / "iou.png"
    png.write_bytes(b"the previous png")

    def half_then_crash(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG\r\n\x1a\nhalf")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", half_then_crash)
    report = {name: {"2": {"mean_iou": 0.5, "peak_iou": 0.8}} for name in ("ev", "depth")}
    with pytest.raises(OSError, match="disk full"):
        plot_tracking(report, str(png))
    assert png.read_bytes() == b"the previous png"
    assert leftovers(tmp_path) == []


def test_a_plot_path_without_suffix_is_a_png_under_that_name(tmp_path):
    from evplanner.experiments.plots import plot_tracking

    report = {name: {"2": {"mean_iou": 0.5, "peak_iou": 0.8}, "4": {"mean_iou": 0.4, "peak_iou": 0.7}} for name in ("ev", "depth")}
    plot_tracking(report, str(tmp_path / "sub" / "iou"))
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["iou"]
    assert (tmp_path / "sub" / "iou").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_crash_mid_model_save_keeps_the_previous_model(tmp_path, monkeypatch):
    import numpy as np

    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load
    from evplanner.pgnn.model import interpolation_baseline

    model = interpolation_baseline(load(files.DATASET))
    (tmp_path / "m.npz").write_bytes(b"previous weights")
    (tmp_path / "m.json").write_bytes(b"previous meta")

    def half_then_crash(file, *a, **k):
        Path(file).write_bytes(b"PK\x03\x04half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", half_then_crash)
    with pytest.raises(OSError, match="disk full"):
        model.save(tmp_path / "m")
    assert (tmp_path / "m.npz").read_bytes() == b"previous weights"
    assert (tmp_path / "m.json").read_bytes() == b"previous meta"
    assert leftovers(tmp_path) == []


def test_atomic_output_replaces_only_on_success(tmp_path):
    from evplanner.safepath import atomic_output

    target = tmp_path / "new" / "out.rrd"
    with pytest.raises(ValueError):
        with atomic_output(target) as tmp:
            assert tmp.parent == target.parent and tmp.name.startswith(".out.rrd.") and tmp.name.endswith(".rrd")
            tmp.write_bytes(b"half")
            raise ValueError
    assert list(target.parent.iterdir()) == []
    target.write_bytes(b"old")
    target.chmod(0o640)
    with atomic_output(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and target.stat().st_mode & 0o777 == 0o640
    assert [p.name for p in target.parent.iterdir()] == ["out.rrd"]


def test_atomic_output_writes_through_a_symlink(tmp_path):
    from evplanner.safepath import atomic_output

    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    with atomic_output(link) as tmp:
        tmp.write_text("new")
    assert link.is_symlink() and real.read_text() == "new"


@pytest.fixture
def shipped_untouched():
    """Fail if the shipped PgNN files change, and put them back so a failure cannot damage the tree."""
    from evplanner.pgnn import files

    paths = [files.DATASET, *(files.PGNN.with_suffix(s) for s in (".npz", ".json")), *(files.ANN.with_suffix(s) for s in (".npz", ".json"))]
    before = {p: p.read_bytes() for p in paths}
    yield
    changed = [p for p in paths if p.read_bytes() != before[p]]
    for p in changed:
        p.write_bytes(before[p])
    assert changed == [], f"shipped files changed: {[p.name for p in changed]}"


def test_pgnn_train_writes_under_recordings_by_default(tmp_path, shipped_untouched):
    p = run("pgnn", "train", "--epochs", "1", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["model"] == "recordings/pgnn/pgnn"
    meta = json.loads((tmp_path / "recordings/pgnn/pgnn.json").read_text())
    assert meta["info"]["kind"] == "pgnn" and meta["info"]["params"]["epochs"] == 1
    assert (tmp_path / "recordings/pgnn/pgnn.npz").read_bytes()[:2] == b"PK"


def test_pgnn_train_refuses_a_path_into_the_shipped_data(tmp_path, shipped_untouched):
    from evplanner.pgnn import files

    p = run("pgnn", "train", "--epochs", "1", "--lambda", "0", "--output", str(files.ANN), cwd=tmp_path)
    one_line_error(p, "--replace-shipped")
    assert "--replace-shipped" in run("pgnn", "train", "--help").stdout
    p = run("pgnn", "train", "--epochs", "1", "-o", str(tmp_path / "m"), "--replace-shipped", cwd=tmp_path)
    one_line_error(p, "not both")


def test_pgnn_train_replace_shipped_writes_the_shipped_path(tmp_path, monkeypatch, capsys):
    from evplanner.cli import main
    from evplanner.pgnn import files

    monkeypatch.setattr(files, "ANN", tmp_path / "data" / "ann")
    assert main(["pgnn", "train", "--epochs", "1", "--lambda", "0", "--replace-shipped", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["model"] == str(tmp_path / "data" / "ann")
    assert json.loads((tmp_path / "data" / "ann.json").read_text())["info"]["kind"] == "ann"


@pytest.fixture
def small_sweep(monkeypatch):
    """`pgnn dataset` without its 600 flights: the sweep answers with part of the shipped dataset."""
    import msgspec

    from evplanner.experiments import energy_sweep
    from evplanner.pgnn import dataset, files

    ds = dataset.load(files.DATASET)
    small = msgspec.structs.replace(ds, samples=ds.samples[:7])
    monkeypatch.setattr(energy_sweep, "sweep", lambda **kw: small)
    return small


def test_pgnn_dataset_writes_under_recordings_by_default(tmp_path, monkeypatch, capsys, small_sweep, shipped_untouched):
    from evplanner.cli import main
    from evplanner.pgnn.dataset import load

    monkeypatch.chdir(tmp_path)
    assert main(["pgnn", "dataset", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["dataset"] == "recordings/pgnn/energy_sweep.json"
    assert load(tmp_path / "recordings/pgnn/energy_sweep.json") == small_sweep
    assert leftovers(tmp_path / "recordings/pgnn") == []


def test_pgnn_dataset_refuses_the_shipped_file_without_the_flag(tmp_path, monkeypatch, capsys, small_sweep, shipped_untouched):
    from evplanner.cli import main
    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load

    assert main(["pgnn", "dataset", "--output", str(files.DATASET)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--replace-shipped" in err[0]
    assert "--replace-shipped" in run("pgnn", "dataset", "--help").stdout
    monkeypatch.setattr(files, "DATASET", tmp_path / "data" / "energy_sweep.json")
    assert main(["pgnn", "dataset", "--replace-shipped", "--json"]) == 0
    assert load(tmp_path / "data" / "energy_sweep.json") == small_sweep
