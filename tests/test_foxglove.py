"""`export --foxglove`: a recorded perception flight rewritten in Foxglove's schemas, read back by
the `mcap` reader (channels, JSON, times) and by Rerun's MCAP decoder (an independent protobuf
decoder driven by the schemas in the file) and CLI."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from foxglove import messages as fm
from mcap.reader import make_reader

from evplanner.config import FlightConfig
from evplanner.errors import ConfigError, EvplannerError
from evplanner.io.foxglove import TOPICS, box_outline_px, export_foxglove
from evplanner.io.recording import Recorder, read_messages, stream_suffix
from evplanner.messages import Array, CameraFrame, DepthFrame, DroneStateMsg, Header, SimState, encode
from evplanner.runtime.pipeline import Pipeline
from evplanner.scenario import Scenario
from evplanner.tracking.latency import load_calibration
from evplanner.tracking.params import PerceptionParams
from evplanner.world.camera import CameraParams, intrinsics

RERUN = shutil.which("rerun", path=str(Path(sys.executable).parent))
"""rerun-sdk's own CLI, beside this interpreter."""
CONFIG = FlightConfig(scenario=Scenario(depth_m=3.0, gate_y_m=1.0), tracker="depth", seed=6, perception=PerceptionParams(camera_after_commit=False))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One lockstep perception flight (both trackers run), recorded, exported; and the source decoded."""
    folder = tmp_path_factory.mktemp("foxglove")
    src, dst = folder / "flight.mcap", folder / "flight.foxglove.mcap"
    with Pipeline(run_id="foxglove", perception=True, record_path=str(src)) as p:
        assert p.fly(CONFIG).result.success
    summary = export_foxglove(src, dst)
    by_stream: dict[str, list] = {}
    for m in read_messages(src):
        by_stream.setdefault(stream_suffix(m.topic), []).append((m.log_time_ns, m.decoded()))
    return src, dst, summary, by_stream


def _mcap(path):
    """(channel topic -> (schema name, schema encoding, message encoding, schema data), topic -> [(log time, raw data)], statistics)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding, c.message_encoding, summary.schemas[c.schema_id].data)
                    for c in summary.channels.values()}
        msgs: dict[str, list] = {}
        for _, ch, m in reader.iter_messages(log_time_order=False):
            msgs.setdefault(ch.topic, []).append((m.log_time, bytes(m.data)))
        return channels, msgs, summary.statistics


def _rerun_rows(path, topic: str, decoders=("protobuf",)) -> list[tuple[int, dict]]:
    """(log time, decoded row) of one topic by Rerun's MCAP reader, in log-time order."""
    from rerun.chunk import McapReader

    rows = []
    reader = McapReader(path, decoders=list(decoders), include_topic_regex=[f"^{re.escape(topic)}$"])
    for chunk in reader.stream().collect().stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        log_ns = rb.column("message_log_time").cast(pa.int64()).to_pylist()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names if ":" in n}
        rows += [(log_ns[i], {n: v[i] for n, v in cols.items()}) for i in range(rb.num_rows)]
    return sorted(rows, key=lambda r: r[0])


def _proto(rows, name: str) -> list[tuple[int, dict]]:
    return [(t, r[f"foxglove.{name}:message"][0]) for t, r in rows]


def _ns(ts: dict) -> int:
    return ts["seconds"] * 1_000_000_000 + ts["nanos"]


def _stamp_ns(s, flight: int, stamp_s: float) -> int:
    """Where the export puts sim time `stamp_s` of `flight`: on the timeline of its first state's
    log time (in lockstep the recorder logs at sim time, so this is the log time itself)."""
    t0, first = next((t, st) for t, st in s["sim/state"] if st.header.flight == flight)
    return t0 - round(first.header.stamp_s * 1e9) + round(stamp_s * 1e9)


def test_every_stream_has_its_channel_with_the_published_schemas_and_the_counts(exported):
    src, dst, summary, s = exported
    channels, msgs, stats = _mcap(dst)
    states, frames, depth = s["sim/state"], s["sim/frame"], s["sensor/depth"]
    images = [f for _, f in frames if f.intensity is not None]
    ev, dep, fr = [d for _, d in s["track/ev"]], [d for _, d in s["track/depth"]], [d for _, d in s["track/frame"]]
    assert 0 < len(images) < len(frames) and len(depth) > 0 and len(ev) > 0 and len(dep) > 0 and len(fr) > 0 and len(s["sensor/intensity"]) > 0
    expected = {
        TOPICS["image"]: ("foxglove.RawImage", len(images)), TOPICS["depth"]: ("foxglove.RawImage", len(depth)),
        TOPICS["calibration"]: ("foxglove.CameraCalibration", len(images) + len(depth)),
        TOPICS["tf"]: ("foxglove.FrameTransform", 2 * len(states) + len(frames)),
        TOPICS["truth_box"]: ("foxglove.ImageAnnotations", sum(f.gate_box is not None for _, f in frames)),
        TOPICS["events"]: ("foxglove.ImageAnnotations", len(s["sensor/events"])),
        "/camera/annotations/ev": ("foxglove.ImageAnnotations", sum(d.box is not None for d in ev)),
        "/camera/annotations/depth": ("foxglove.ImageAnnotations", sum(d.box is not None for d in dep)),
        "/scene/detection/depth": ("foxglove.SceneUpdate", sum(d.position_m is not None for d in dep)),
        TOPICS["ring"]: ("foxglove.SceneUpdate", 1), TOPICS["drone"]: ("foxglove.SceneUpdate", 1),
        TOPICS["planned_path"]: ("foxglove.SceneUpdate", len(s["plan/trajectory"])),
        TOPICS["log"]: ("foxglove.Log", 2),  # the reset and the outcome
        TOPICS["state"]: ("evplanner.StatePlot", len(states)), TOPICS["rotors"]: ("evplanner.RotorPlot", len(s["control/rotors"])),
        "/plot/detection/ev": ("evplanner.DetectionPlot", len(ev)), "/plot/detection/depth": ("evplanner.DetectionPlot", len(dep)),
        TOPICS["frame_camera"]: ("foxglove.RawImage", len(s["sensor/intensity"])),
        "/camera/annotations/frame": ("foxglove.ImageAnnotations", sum(d.box is not None for d in fr)),
        "/scene/detection/frame": ("foxglove.SceneUpdate", sum(d.position_m is not None for d in fr)),
        "/plot/detection/frame": ("evplanner.DetectionPlot", len(fr)),
        TOPICS["events_plot"]: ("evplanner.EventsPlot", len(s["sensor/events"])), TOPICS["trajectory"]: ("evplanner.TrajectoryPlot", 1),
        TOPICS["outcome"]: ("evplanner.Outcome", 1),
    }
    for topic, (schema, n) in expected.items():
        name, schema_enc, msg_enc, data = channels[topic]
        assert (name, len(msgs[topic]), summary["channels"][topic]) == (schema, n, n), topic
        if schema.startswith("foxglove."):  # the package's own descriptor, protobuf-encoded
            assert (schema_enc, msg_enc) == ("protobuf", "protobuf") and data == getattr(fm, schema.split(".")[1]).get_schema().data, topic
        else:
            assert (schema_enc, msg_enc) == ("jsonschema", "json") and json.loads(data)["type"] == "object", topic
    # flown path: an update every 12th state and on the sim's `done` states, one at the outcome
    assert summary["channels"][TOPICS["flown_path"]] == sum(i % 12 == 0 or st.phase == "done" for i, (_, st) in enumerate(states, 1)) + 1
    assert summary["messages"] == stats.message_count == sum(summary["channels"].values()) == sum(len(v) for v in msgs.values())
    assert summary["bad"] == 0 and summary["complete"] is True
    assert summary["unused"] == {"ctl/ack": len(s["ctl/ack"]), "rec/status": len(s["rec/status"])}
    assert summary["source_messages"] == sum(len(v) for v in s.values())
    assert summary["source"] == str(src) and summary["output"] == str(dst)


def test_images_decode_to_the_source_pixels_at_the_source_times(exported):
    _, dst, _, s = exported
    frames = {t: f for t, f in s["sim/frame"] if f.intensity is not None}
    images = _proto(_rerun_rows(dst, TOPICS["image"]), "RawImage")
    assert [t for t, _ in images] == sorted(frames)  # every image, at its source log time
    for t, img in images:
        src = frames[t].intensity.numpy()
        assert (img["width"], img["height"], img["encoding"], img["step"], img["frame_id"]) == (320, 240, "mono8", 320, "camera")
        assert img["data"] == src.tobytes()
        assert _ns(img["timestamp"]) == _stamp_ns(s, frames[t].header.flight, frames[t].header.stamp_s)
    depth = {t: d for t, d in s["sensor/depth"]}
    exported_depth = _proto(_rerun_rows(dst, TOPICS["depth"]), "RawImage")
    assert [t for t, _ in exported_depth] == sorted(depth)
    for t, img in exported_depth:
        d = depth[t]
        assert (img["width"], img["height"], img["encoding"], img["step"]) == (320, 240, "16UC1", 640)
        np.testing.assert_array_equal(np.frombuffer(img["data"], "<u2").reshape(240, 320), d.depth_mm.numpy())
        # stamped at its capture (the camera frame it was taken from), logged when it became available
        assert _ns(img["timestamp"]) == _stamp_ns(s, d.header.flight, d.header.source_stamp_s) < t
    # Rerun's Foxglove decoder sees them as images too: 8-bit and 16-bit single channel
    semantic = _rerun_rows(dst, TOPICS["depth"], decoders=("foxglove", "protobuf"))
    assert len(semantic) == len(depth) and {r["Image:format"][0]["channel_datatype"] for _, r in semantic} == {8}  # U16


def test_transforms_put_the_drone_and_camera_where_the_sim_had_them(exported):
    _, dst, _, s = exported
    tf = _proto(_rerun_rows(dst, TOPICS["tf"]), "FrameTransform")
    assert {m["parent_frame_id"] for _, m in tf} == {"world"}
    drone = [(t, m) for t, m in tf if m["child_frame_id"] == "drone"]
    assert [t for t, _ in drone] == [t for t, _ in s["sim/state"]]
    for (t, m), (_, st) in zip(drone, s["sim/state"]):
        tr, q = m["translation"], m["rotation"]
        assert (tr["x"], tr["y"], tr["z"]) == st.drone.pos_m and (q["x"], q["y"], q["z"], q["w"]) == st.drone.quat_xyzw
        assert _ns(m["timestamp"]) == _stamp_ns(s, st.header.flight, st.header.stamp_s)
    camera = [m for _, m in tf if m["child_frame_id"] == "camera"]
    assert [(m["translation"]["x"], m["translation"]["y"], m["translation"]["z"]) for m in camera] == [f.camera_pos_m for _, f in s["sim/frame"]]
    ring = [m for _, m in tf if m["child_frame_id"] == "ring"]
    assert [m["translation"]["y"] for m in ring] == [st.gate_y_m for _, st in s["sim/state"]]
    # where the flight's run put the gate (its seed's variation), not the nominal -2.0, 1.5
    gate = CONFIG.world.gate
    assert {(m["translation"]["x"], m["translation"]["z"]) for m in ring} == {(gate.plane_x_m, gate.centre_z_m)}
    assert (gate.plane_x_m, gate.centre_z_m) != (-2.0, 1.5)
    # the ring: a loop of the tube's centre line, as thick as the tube, locked to its frame
    (_, scene), = _proto(_rerun_rows(dst, TOPICS["ring"]), "SceneUpdate")
    ent = scene["entities"][0]
    line = ent["lines"][0]
    radii = {round(float(np.hypot(p["y"], p["z"])), 9) for p in line["points"]}
    assert (ent["frame_id"], ent["frame_locked"], len(line["points"]), line["thickness"], radii) == ("ring", True, 64, 0.1, {0.95})


def test_detection_boxes_sit_on_the_frame_they_came_from(exported):
    _, dst, _, s = exported
    frame_ns = {f.header.stamp_s: _stamp_ns(s, f.header.flight, f.header.stamp_s) for _, f in s["sim/frame"]}
    depth_image_ns = {_ns(m["timestamp"]) for _, m in _proto(_rerun_rows(dst, TOPICS["depth"]), "RawImage")}
    for tracker in ("depth", "ev"):
        dets = sorted(((t, d) for t, d in s[f"track/{tracker}"] if d.box is not None), key=lambda x: x[0])
        anns = _proto(_rerun_rows(dst, f"/camera/annotations/{tracker}"), "ImageAnnotations")
        assert [t for t, _ in anns] == [t for t, _ in dets] and len(dets) > 3
        for (_, a), (_, d) in zip(anns, dets):
            (outline,) = a["points"]
            assert outline["type"]["name"] == "LINE_LOOP"
            assert [(p["x"], p["y"]) for p in outline["points"]] == box_outline_px(d.box) == [
                (d.box.u_min, d.box.v_min), (d.box.u_max + 1, d.box.v_min), (d.box.u_max + 1, d.box.v_max + 1), (d.box.u_min, d.box.v_max + 1)]
            stamp = _ns(a["timestamp"])
            assert stamp == _ns(outline["timestamp"]) == _ns(a["texts"][0]["timestamp"])
            if tracker == "depth":  # its depth image's capture: Foxglove's synchronised overlay shows it on that image
                assert stamp == frame_ns[d.header.source_stamp_s] and stamp in depth_image_ns
            else:  # the frame whose emulation delivered the SNN step's last events
                frame_s = d.header.source_stamp_s + d.stages.sensor_s
                nearest = min(frame_ns, key=lambda f: abs(f - frame_s))
                assert abs(nearest - frame_s) < 1e-9 and stamp == frame_ns[nearest]


def test_scalar_channels_are_plain_json_with_the_recorded_values(exported):
    _, dst, _, s = exported
    _, msgs, _ = _mcap(dst)
    state = [(t, json.loads(d)) for t, d in msgs[TOPICS["state"]]]
    assert [t for t, _ in state] == [t for t, _ in s["sim/state"]]
    assert [m["energy_j"] for _, m in state] == [st.energy_j for _, st in s["sim/state"]]
    assert [m["rotor_speed_rad_s"] for _, m in state] == [list(st.drone.rotor_speed_rad_s) for _, st in s["sim/state"]]
    assert state[-1][1]["energy_j"] > 0 and {m["phase"] for _, m in state} <= {"hover", "flight", "settle", "done"}
    det = [json.loads(d) for _, d in msgs["/plot/detection/depth"]]
    assert [m["latency_ms"] for m in det] == [(d.header.stamp_s - d.header.source_stamp_s) * 1e3 for _, d in s["track/depth"]]
    wall_ms = load_calibration().wall_s["depth"] * 1e3  # the one-frame readout and a wall part from the calibration (the default)
    assert det and all(1000 / 30 + wall_ms.min() - 1e-9 <= m["latency_ms"] <= 1000 / 30 + wall_ms.max() + 1e-9 for m in det)
    rotors = [json.loads(d) for _, d in msgs[TOPICS["rotors"]]]
    assert [m["omega_cmd_rad_s"] for m in rotors] == [list(r.omega_cmd_rad_s) for _, r in s["control/rotors"]]
    (outcome,) = [json.loads(d) for _, d in msgs[TOPICS["outcome"]]]
    assert outcome["result"]["success"] is True and outcome["result"]["energy_j"] == s["sim/outcome"][0][1].result.energy_j
    (traj,) = [json.loads(d) for _, d in msgs[TOPICS["trajectory"]]]
    assert traj["t_traj_s"] == s["plan/trajectory"][0][1].t_traj_s and traj["tracker"] == "depth"


@pytest.mark.skipif(RERUN is None, reason="rerun-sdk's CLI is not beside this Python")
def test_rerun_cli_checks_and_converts_the_export(exported, tmp_path):
    from rerun.chunk import RrdReader

    _, dst, summary, s = exported
    check = subprocess.run([RERUN, "mcap", "check", str(dst)], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr
    rows = [line.split() for line in check.stdout.splitlines() if line.split()[:1] in (["ok"], ["PROBLEM"])]
    assert len(rows) == len(summary["channels"]) and all(r[0] == "ok" for r in rows), check.stdout  # every channel in log-time order
    rrd = tmp_path / "x.rrd"
    conv = subprocess.run([RERUN, "mcap", "convert", "-d", "foxglove", "-d", "protobuf", "-o", str(rrd), str(dst)], capture_output=True, text=True, timeout=60)
    assert conv.returncode == 0, conv.stderr
    n_images = sum(c.num_rows for c in RrdReader(rrd).stream().collect().stream()
                   if c.entity_path == TOPICS["image"] and not c.is_static and "Image:buffer" in c.to_record_batch().schema.names)
    assert n_images == sum(f.intensity is not None for _, f in s["sim/frame"])


def test_refuses_to_write_over_the_input_or_an_existing_file(exported, tmp_path):
    src, dst, _, _ = exported
    before = src.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    for out in (src, link, dst):
        with pytest.raises(ConfigError, match="input|exists"):
            export_foxglove(src, out)
    assert src.read_bytes() == before and sorted(p.name for p in src.parent.iterdir()) == sorted([src.name, dst.name])
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(EvplannerError, match="not an MCAP file"):
        export_foxglove(not_mcap, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def _state(k: int) -> SimState:
    d = DroneStateMsg(pos_m=(0.1 * k, 0.0, 1.5), quat_xyzw=(0.0, 0.0, 0.0, 1.0), vel_m_s=(0.0, 0.0, 0.0), omega_body_rad_s=(0.0, 0.0, 0.0),
                      rotor_speed_rad_s=[500.0] * 4, rotor_accel_rad_s2=[0.0] * 4)
    return SimState(header=Header(stamp_s=k / 240, tick=k), drone=d, gate_y_m=0.5, gate_vy_m_s=0.8, energy_j=float(k), power_w=60.0, phase="hover")


def test_bad_messages_are_skipped_and_counted_and_the_rest_exported(tmp_path, capsys):
    k = intrinsics(CameraParams(width_px=32, height_px=24))
    src = tmp_path / "bad.mcap"
    rec = Recorder(src, {"run_id": "bad"})
    t0 = 1_700_000_000_000_000_000
    rec.write("evp/bad/sim/state", encode(_state(0)), log_time_ns=t0)
    rec.write("evp/bad/sim/state", b"\xc1 not msgpack", log_time_ns=t0 + 1)  # undecodable
    rec.write("evp/bad/sim/state", encode(_state(1))[:-3], log_time_ns=t0 + 2)  # truncated payload
    broken = Array("|u1", [24, 32], memoryview(b"\x00" * 10))  # shape and bytes disagree
    rec.write("evp/bad/sim/frame", encode(CameraFrame(header=Header(stamp_s=0.0, tick=0), intensity=broken, intrinsics=k, camera_pos_m=(0.0, 0.0, 1.5),
                                                      camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0))), log_time_ns=t0 + 3)
    float_depth = Array.of(np.full((24, 32), 4.0, np.float32))  # not uint16 millimetres
    rec.write("evp/bad/sensor/depth", encode(DepthFrame(header=Header(stamp_s=0.0, tick=0), depth_mm=float_depth, intrinsics=k, camera_pos_m=(0.0, 0.0, 1.5),
                                                        camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0))), log_time_ns=t0 + 4)
    img = np.arange(24 * 32, dtype=np.uint8).reshape(24, 32)
    rec.write("evp/bad/sim/frame", encode(CameraFrame(header=Header(stamp_s=1 / 240, tick=1), intensity=Array.of(img), intrinsics=k, camera_pos_m=(0.0, 0.0, 1.5),
                                                      camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0))), log_time_ns=t0 + 5)
    rec.write("evp/bad/ctl/ack", b"whatever", log_time_ns=t0 + 6)  # a stream with nothing to show: not even decoded
    rec.write("elsewhere/topic", b"raw", log_time_ns=t0 + 7)
    rec.finish()
    out = tmp_path / "bad.foxglove.mcap"
    summary = export_foxglove(src, out, progress=True)
    err = capsys.readouterr().err
    assert "export foxglove" in err and "8/8" in err  # the bar, with the summary's message count as its total
    assert (summary["bad"], summary["bad_by_stream"]) == (4, {"sensor/depth": 1, "sim/frame": 1, "sim/state": 2})
    assert summary["unused"] == {"ctl/ack": 1, "unknown": 1} and summary["source_messages"] == 8
    channels, msgs, _ = _mcap(out)
    assert [t for t, _ in msgs[TOPICS["tf"]]] == [t0, t0, t0 + 5]  # drone and ring of the good state, the good frame's camera
    assert [t for t, _ in msgs[TOPICS["image"]]] == [t0 + 5] and TOPICS["depth"] not in msgs
    (_, image), = _proto(_rerun_rows(out, TOPICS["image"]), "RawImage")
    assert (image["width"], image["height"], image["data"]) == (32, 24, img.tobytes())
    assert json.loads(msgs[TOPICS["state"]][0][1])["energy_j"] == 0.0
    with open(out, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert meta["run"] == {"run_id": "bad"} and meta["foxglove_export"]["bad"] == "4"


def test_a_truncated_recording_exports_what_it_has(exported, tmp_path):
    """A killed recorder's file (no summary): every complete chunk is exported, and the summary says so."""
    src, _, full, _ = exported
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    summary = export_foxglove(cut, tmp_path / "cut.foxglove.mcap")
    assert summary["complete"] is False and summary["bad"] == 0
    assert 0 < summary["source_messages"] < full["source_messages"] and 0 < summary["messages"] < full["messages"]
    assert _mcap(tmp_path / "cut.foxglove.mcap")[2].message_count == summary["messages"]
