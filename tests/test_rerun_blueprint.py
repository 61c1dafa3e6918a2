"""The Rerun files, read back with Rerun's own reader: the layout travels with every file and names
only paths that hold data, every camera image of a recording is converted (as PNG), sim time is
the messages' stamps with flights one after the other, `rerun rrd verify` accepts the files, and
`open_viewer` opens a .rrd, or an .mcap through its sibling .rrd, without overwriting anything."""

import stat
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from evplanner.errors import ConfigError, EvplannerError
from evplanner.io import viewer
from evplanner.io.observers import LIVE_VIEW_RATE_HZ
from evplanner.io.recording import read_messages, stream_suffix

RERUN = Path(sys.executable).parent / "rerun"
NS = 1e9


def _chunks(path, blueprint: bool = False):
    from rerun.chunk import RrdReader

    r = RrdReader(path)
    store = r.blueprints()[0] if blueprint else None
    return list(r.stream(store=store))


def _column(col) -> list:
    import pyarrow as pa

    return (col.cast(pa.int64()) if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type) else col).to_pylist()


def _rows(chunks) -> dict[str, list[dict]]:
    """Temporal rows per entity path (without the leading '/'): {column: value} each, times in
    integer nanoseconds."""
    out: dict[str, list[dict]] = {}
    for c in chunks:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        cols = {n: _column(rb.column(n)) for n in rb.schema.names}
        out.setdefault(c.entity_path.lstrip("/"), []).extend({n: v[i] for n, v in cols.items()} for i in range(rb.num_rows))
    return out


def _layout(path) -> tuple[list[tuple[str, str, list[str]]], list[str]]:
    """(class, origin, contents) of every view in the file's blueprint, and the time panel's timeline."""
    views: dict[str, dict] = {}
    timeline = []
    for c in _chunks(path, blueprint=True):
        rb = c.to_record_batch()
        cols = {n: _column(rb.column(n))[-1] for n in rb.schema.names}
        ep = c.entity_path
        if ep.startswith("/view/"):
            v = views.setdefault(ep.split("/")[2], {})
            for key, col in (("class", "ViewBlueprint:class_identifier"), ("origin", "ViewBlueprint:space_origin"), ("contents", "ViewContents:query")):
                if cols.get(col) is not None:
                    v[key] = cols[col]
        elif cols.get("TimePanelBlueprint:timeline") is not None:
            timeline = cols["TimePanelBlueprint:timeline"]
    return [(v["class"][0], v["origin"][0], v["contents"]) for v in views.values()], timeline


def _referenced(views) -> set[str]:
    """The entity paths a layout names: origins and contents, `$origin` resolved, `/**` kept."""
    refs = set()
    for _, origin, contents in views:
        refs.add(origin.strip("/") + "/**" if origin != "/" else "/**")
        for q in contents:
            q = q.removeprefix("+ ").removeprefix("- ").strip().replace("$origin", origin.rstrip("/"))
            refs.add(q.lstrip("/"))
    return refs


def _exists(ref: str, entities: set[str]) -> bool:
    if ref.endswith("/**"):
        base = ref[:-3].strip("/")
        return any(e == base or e.startswith(base + "/") or not base for e in entities)
    return ref in entities


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One EV flight over the services, recorded to MCAP (every camera image) and mirrored live to
    a .rrd, and the MCAP converted: (mcap, live rrd, converted rrd, the MCAP's messages by stream)."""
    folder = tmp_path_factory.mktemp("rerun")
    mcap, live, conv = folder / "flight.mcap", folder / "live.rrd", folder / "converted.rrd"
    p = subprocess.run([sys.executable, "-m", "evplanner", "fly", "--tracker", "ev", "--depth", "3", "--record", str(mcap), "--record-frames", "--rrd", str(live), "--json"],
                       capture_output=True, text=True, timeout=180, cwd=folder)
    assert p.returncode == 0, p.stderr
    viewer.mcap_to_rrd(str(mcap), str(conv), run_id="flight")
    msgs: dict[str, list] = {}
    for m in read_messages(mcap):
        if stream_suffix(m.topic) is not None:
            msgs.setdefault(stream_suffix(m.topic), []).append(m.decoded())
    return mcap, live, conv, msgs


@pytest.mark.parametrize("which", ["live", "converted"])
def test_the_file_carries_the_layout_and_every_path_it_names_holds_data(flight, which):
    path = flight[1] if which == "live" else flight[2]
    views, timeline = _layout(path)
    assert Counter(cls for cls, _, _ in views) == {"2D": 2, "3D": 1, "TimeSeries": 4, "TextLog": 1}
    assert timeline == ["sim_time"]
    rows = _rows(_chunks(path))
    entities = set(rows)
    missing = sorted(r for r in _referenced(views) if not _exists(r, entities))
    # The live viewer sees depth only on the camera frames it gets (its `sim/frame` input keeps
    # the newest sample, and `sensor/depth` is not among its inputs): a fast lockstep flight can
    # leave it none. A conversion has every depth frame of the recording.
    assert missing == [] or (which == "live" and missing == [viewer.DEPTH])
    # what the camera view overlays: the image, the events, both trackers' boxes, the truth box
    for entity in (viewer.INTENSITY, viewer.EVENTS, f"{viewer.DETECTION_BOX}/ev", f"{viewer.DETECTION_BOX}/depth", viewer.TRUTH_BOX,
                   f"{viewer.LATENCY}/ev", f"{viewer.LATENCY}/depth", viewer.POWER, viewer.ENERGY, viewer.ROTORS, "world/drone", "world/planned_path"):
        assert len(rows.get(entity, [])) >= 1, entity
    assert len(rows.get(viewer.DEPTH, [])) >= (1 if which == "converted" else 0)
    assert all(len(r["Scalars:scalars"]) == 4 for r in rows[viewer.ROTORS])
    colors = {t: {c for r in rows[f"{viewer.DETECTION_BOX}/{t}"] for c in r["Boxes2D:colors"]} for t in ("ev", "depth")}
    truth = {c for r in rows[viewer.TRUTH_BOX] for c in r["Boxes2D:colors"]}
    assert len(colors["ev"]) == len(colors["depth"]) == len(truth) == 1 and len(colors["ev"] | colors["depth"] | truth) == 3


def test_every_camera_image_and_event_batch_of_the_recording_is_converted_compressed(flight):
    import rerun as rr

    _, _, conv, msgs = flight
    rows = _rows(_chunks(conv))
    frames = [f for f in msgs["sim/frame"] if f.intensity is not None]
    images = rows[viewer.INTENSITY]
    assert len(frames) >= 5 and len(images) == len(frames)
    assert {r["EncodedImage:media_type"][0] for r in images} == {"image/png"}
    raw_bytes = sum(f.intensity.numpy().nbytes for f in frames)
    png_bytes = sum(len(r["EncodedImage:blob"][0]) for r in images)
    assert png_bytes < raw_bytes / 3, (png_bytes, raw_bytes)
    assert sorted(r["sim_time"] for r in images) == sorted(round(f.header.stamp_s * NS) for f in frames)
    # one overlay per event batch (a conversion thins nothing but depth)
    assert len(rows[viewer.EVENTS]) == len(msgs["sensor/events"]) >= 5
    # depth at most DEPTH_VIEW_RATE_HZ, from the sensor's frames
    stamps, last = [], None
    for d in msgs["sensor/depth"]:
        t = d.header.source_stamp_s
        if last is None or t < last or t >= last + 1 / viewer.DEPTH_VIEW_RATE_HZ - 1e-9:
            stamps.append(t)
            last = t
    depth = rows[viewer.DEPTH]
    assert 1 <= len(depth) == len(stamps) < len(msgs["sensor/depth"])
    u16 = int(rr.ChannelDatatype.U16.value)
    assert {(f["width"], f["height"], f["channel_datatype"]) for r in depth for f in r["DepthImage:format"]} == {(320, 240, u16)}
    assert all(r["DepthImage:meter"] == [1000.0] for r in depth)  # millimetres
    for tracker in ("ev", "depth"):
        boxed = sum(d.box is not None for d in msgs[f"track/{tracker}"])
        assert boxed >= 1 and len(rows[f"{viewer.DETECTION_BOX}/{tracker}"]) == boxed
        assert len(rows[f"{viewer.LATENCY}/{tracker}"]) == len(msgs[f"track/{tracker}"])


def _seconds(t_ns: int) -> float:
    return t_ns / NS


def test_sim_time_is_the_states_stamps_and_the_live_file_keeps_its_rates(flight):
    _, live, conv, msgs = flight
    states = [s.header.stamp_s for s in msgs["sim/state"]]
    t = [_seconds(r["sim_time"]) for r in _rows(_chunks(conv))["world/drone"]]
    assert len(t) == len(states)
    assert min(t) == pytest.approx(min(states), abs=1e-9) and max(t) == pytest.approx(max(states), abs=1e-9)
    rows = _rows(_chunks(live))
    for entity, rate_hz in ((viewer.INTENSITY, LIVE_VIEW_RATE_HZ), ("world/drone", LIVE_VIEW_RATE_HZ), (viewer.DEPTH, viewer.DEPTH_VIEW_RATE_HZ)):
        assert len(rows.get(entity, [])) >= (0 if entity == viewer.DEPTH else 1)  # depth: see the layout test
        for flight_id in {r["flight"] for r in rows.get(entity, [])}:
            ts = np.sort([_seconds(r["sim_time"]) for r in rows[entity] if r["flight"] == flight_id])
            assert ts[-1] <= max(states) + 1e-9
            assert np.all(np.diff(ts) >= 1 / rate_hz - 1e-6), (entity, np.diff(ts).min())
    assert "log_time" not in _chunks(live)[-1].timeline_names


def test_rerun_verifies_both_files(flight):
    _, live, conv, _ = flight
    v = subprocess.run([str(RERUN), "rrd", "verify", str(live), str(conv)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stderr
    assert "2 files verified without error" in v.stdout + v.stderr


def test_flights_one_after_the_other_do_not_overlap_on_sim_time(tmp_path):
    """Two flights (ids 3 and 4) of 2.5 s each: the second starts at 100 s, the slate cleaned."""
    from evplanner.messages import DroneStateMsg, Header, SimState

    path = tmp_path / "two.rrd"
    rec = viewer.new_recording("two")
    viewer.open_sinks(rec, save=path)
    mirror = viewer.RerunMirror(rec)
    drone = DroneStateMsg(pos_m=(0.0, 0.0, 1.5), quat_xyzw=(0.0, 0.0, 0.0, 1.0), vel_m_s=(0.0, 0.0, 0.0), omega_body_rad_s=(0.0, 0.0, 0.0),
                          rotor_speed_rad_s=[500.0] * 4, rotor_accel_rad_s2=[0.0] * 4)
    for flight_id in (3, 4):
        for k in range(601):
            mirror.on_state(SimState(header=Header(stamp_s=k / 240, tick=k, flight=flight_id), drone=drone, gate_y_m=0.0, gate_vy_m_s=0.0,
                                     energy_j=float(k), power_w=60.0, phase="flight"))
    rec.flush()
    rec.disconnect()
    rows = _rows(_chunks(path))
    by_flight: dict[int, list[float]] = {}
    for r in rows["world/drone"]:
        by_flight.setdefault(r["flight"], []).append(_seconds(r["sim_time"]))
    assert sorted(by_flight) == [3, 4]
    assert (min(by_flight[3]), max(by_flight[3])) == (pytest.approx(0.0), pytest.approx(2.5))
    assert (min(by_flight[4]), max(by_flight[4])) == (pytest.approx(100.0), pytest.approx(102.5))
    assert mirror.logged["state"] == 2 * 601 == len(rows[viewer.POWER])
    cleared = [_seconds(r["sim_time"]) for r in rows["world/flown_path"] if r.get("Clear:is_recursive")]
    assert cleared == [pytest.approx(100.0)]


def test_every_plan_of_a_flight_is_drawn_the_flown_one_bright_and_those_it_replaced_faded(tmp_path):
    """A whole-flight perception flight replans: the planned path shows each plan, not only the last."""
    from test_replan import _flight

    result, plans = _flight("ev", "whole-flight")
    assert result.replans >= 2
    path = tmp_path / "plans.rrd"
    rec = viewer.new_recording("plans")
    viewer.open_sinks(rec, save=path)
    mirror = viewer.RerunMirror(rec)
    for m in plans:
        mirror.on_trajectory(m)
    rec.flush()
    rec.disconnect()
    rows = _rows(_chunks(path))["world/planned_path"]
    strips = [r["LineStrips3D:strips"] for r in rows if r.get("LineStrips3D:strips") is not None]
    colours = [r["LineStrips3D:colors"] for r in rows if r.get("LineStrips3D:colors") is not None]
    assert [len(s) for s in strips] == list(range(1, len(plans) + 1))
    assert len(set(colours[-1][:-1])) == 1 and colours[-1][-1] != colours[-1][0]  # the plans replaced faded alike, the flown one apart


@pytest.fixture
def stub_viewer(tmp_path):
    """An executable that records its arguments and CI instead of opening a window."""
    log = tmp_path / "viewer.log"
    stub = tmp_path / "rerun-stub"
    stub.write_text(f'#!/bin/sh\necho "CI=$CI $@" >> {log}\n')
    stub.chmod(stub.stat().st_mode | stat.S_IXUSR)
    return stub, log


def test_open_viewer_opens_a_rrd_as_it_is(flight, stub_viewer, tmp_path, monkeypatch):
    monkeypatch.delenv("FORCE_RERUN_ANALYTICS", raising=False)
    monkeypatch.delenv("CI", raising=False)
    stub, log = stub_viewer
    rrd = flight[2]
    plan = viewer.open_viewer(rrd, dry_run=True)
    assert plan.command == [str(RERUN), str(rrd)] and plan.convert_from is None and plan.env == {"CI": "1"} and plan.returncode is None
    done = viewer.open_viewer(rrd, viewer=str(stub))
    assert done.returncode == 0 and log.read_text().splitlines() == [f"CI=1 {rrd}"]
    monkeypatch.setenv("FORCE_RERUN_ANALYTICS", "1")
    assert viewer.open_viewer(rrd, dry_run=True).env == {}


def test_open_viewer_converts_an_mcap_once_beside_it_and_never_overwrites(flight, stub_viewer, tmp_path, monkeypatch):
    monkeypatch.delenv("FORCE_RERUN_ANALYTICS", raising=False)
    monkeypatch.delenv("CI", raising=False)
    stub, log = stub_viewer
    mcap = tmp_path / "run.mcap"
    mcap.write_bytes(flight[0].read_bytes())
    sibling = tmp_path / "run.rrd"
    plan = viewer.open_viewer(mcap, dry_run=True, viewer=str(stub))
    assert plan.convert_from == mcap and plan.rrd == sibling and plan.command == [str(stub), str(sibling)]
    assert not sibling.exists() and not log.exists()  # a dry run writes nothing
    first = viewer.open_viewer(mcap, viewer=str(stub))
    assert first.convert_from == mcap and first.returncode == 0
    assert sibling.read_bytes()[:4] == viewer.RRD_MAGIC and _layout(sibling)[1] == ["sim_time"]
    before = (sibling.stat().st_mtime_ns, sibling.read_bytes())
    again = viewer.open_viewer(mcap, viewer=str(stub))
    assert again.convert_from is None and (sibling.stat().st_mtime_ns, sibling.read_bytes()) == before
    assert log.read_text().splitlines() == [f"CI=1 {sibling}"] * 2
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


@pytest.mark.parametrize("case", ["sibling not a rrd", "rrd not a rrd", "other suffix", "missing"])
def test_open_viewer_refuses_in_one_line_and_leaves_the_files(flight, tmp_path, case):
    mcap = tmp_path / "run.mcap"
    mcap.write_bytes(flight[0].read_bytes())
    target = {"sibling not a rrd": mcap, "rrd not a rrd": tmp_path / "x.rrd", "other suffix": tmp_path / "x.txt", "missing": tmp_path / "none.rrd"}[case]
    if case == "sibling not a rrd":
        (tmp_path / "run.rrd").write_bytes(b"my notes")
    elif case != "missing":
        target.write_bytes(b"not a recording")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(EvplannerError) as e:
        viewer.open_viewer(target, viewer="/bin/false")
    assert "\n" not in str(e.value) and str(target.name) in str(e.value)
    assert isinstance(e.value, ConfigError) == (case in ("other suffix", "missing"))
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
