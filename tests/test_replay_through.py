"""`evplanner replay REC --through SERVICE`: yesterday's sensor data through today's live service."""

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from evplanner.config import FlightConfig
from evplanner.errors import ConfigError
from evplanner.io.recording import info, read_messages, stream_suffix
from evplanner.runtime.through import replay_through
from evplanner.messages import lockstep_part
from evplanner.runtime.pipeline import Pipeline
from evplanner.scenario import Scenario

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def two_flights(tmp_path_factory):
    """An EV and a Depth flight in one recording (as `evplanner demo` makes)."""
    path = tmp_path_factory.mktemp("rec") / "demo.mcap"
    cfg = FlightConfig(scenario=Scenario(depth_m=3.0, gate_y_m=1.0), tracker="ev", seed=5)
    with Pipeline(run_id="through", perception=True, record_path=str(path)) as p:
        assert p.fly(cfg).result.success
        assert p.fly(msgspec.structs.replace(cfg, tracker="depth")).result.success
    return path


def _detections(path, stream):
    return [lockstep_part(m.decoded()) for m in read_messages(path) if stream_suffix(m.topic) == stream]


def test_one_command_reproduces_the_recorded_ev_detections_with_no_unexpected_gaps(two_flights, tmp_path):
    out = tmp_path / "out.mcap"
    p = subprocess.run([sys.executable, "-m", "evplanner", "replay", str(two_flights), "--through", "tracker_ev", "--rate", "0", "-o", str(out), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    recorded = _detections(two_flights, "track/ev")
    assert rep["identical"] and rep["streams"]["track/ev"] == {"recorded": len(recorded), "live": len(recorded), "identical": True, "first_difference": None}, (rep["streams"], rep["warnings"], rep["replayed"], p.stderr[-2000:])
    assert len(recorded) > 20 and rep["unexpected_gaps"] == 0
    assert not [w for w in rep["warnings"] if "recorder" in w]
    assert _detections(out, "track/ev") == recorded  # the new recording holds the live ones, every box as recorded
    streams = {t.split("/", 2)[2]: s["messages"] for t, s in info(out)["streams"].items()}
    source = {t.split("/", 2)[2]: s["messages"] for t, s in info(two_flights)["streams"].items()}
    for s in ("sensor/events", "sensor/depth", "sim/state", "track/depth"):
        assert streams[s] == source[s]  # the original streams are all there


def test_both_trackers_at_once(two_flights, tmp_path):
    rep = replay_through(two_flights, ["tracker_ev", "tracker_depth"], tmp_path / "both.mcap", rate=0.0)
    assert rep["identical"] and rep["unexpected_gaps"] == 0
    assert rep["streams"]["track/depth"]["live"] == len(_detections(two_flights, "track/depth")) > 5


def test_a_changed_tracker_is_reported_as_a_difference(two_flights, tmp_path, monkeypatch):
    """A diff that cannot fail proves nothing: a tracker whose boxes move by a pixel differs."""
    from evplanner.dataflow import perception

    real = perception.EvTrackerCore.handle

    def shifted(self, msg):
        out = real(self, msg)
        return [(k, msgspec.structs.replace(d, centre_px=(d.centre_px[0] + 1.0, d.centre_px[1])) if k == "track/ev" else d) for k, d in out]

    monkeypatch.setattr(perception.EvTrackerCore, "handle", shifted)
    rep = replay_through(two_flights, ["tracker_ev"], tmp_path / "changed.mcap", rate=0.0)
    assert not rep["identical"] and rep["streams"]["track/ev"]["first_difference"] == 0


def test_through_refuses_what_it_cannot_do(two_flights, tmp_path):
    with pytest.raises(ConfigError, match="not a dataflow service"):
        replay_through(two_flights, ["tracker_rgb"], tmp_path / "x.mcap")
    with pytest.raises(ConfigError, match="write over the input"):
        replay_through(two_flights, ["tracker_ev"], two_flights.parent / "demo.mcap")
    (tmp_path / "taken.mcap").write_bytes(b"x")
    with pytest.raises(ConfigError, match="never overwritten"):
        replay_through(two_flights, ["tracker_ev"], tmp_path / "taken.mcap")
