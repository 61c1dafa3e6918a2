"""`evplanner replay REC --through SERVICE`: yesterday's sensor data through today's live service."""

import json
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
from helpers import cli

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
    p = cli("replay", str(two_flights), "--through", "tracker_ev", "--rate", "0", "-o", str(out), "--json", cwd=REPO)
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
    with pytest.raises(ConfigError, match="taken.mcap exists: pass --force"):
        replay_through(two_flights, ["tracker_ev"], tmp_path / "taken.mcap")
    assert (tmp_path / "taken.mcap").read_bytes() == b"x"


def test_the_controller_replays_exactly_paced_by_its_own_commands(two_flights, tmp_path):
    """Its sim/state input is newest-only: played faster than the controller answers, states are
    overrun (435 of 1289 commands lost in one measurement); paced by its live commands (its acks),
    every one comes back."""
    out = tmp_path / "ctl.mcap"
    p = cli("replay", str(two_flights), "--through", "controller", "--rate", "0", "-o", str(out), "--json", cwd=REPO)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    recorded = [m for m in read_messages(two_flights) if stream_suffix(m.topic) == "control/rotors"]
    assert rep["identical"] and rep["difference"] == "" and rep["unexpected_gaps"] == 0, rep
    # every command of each flight; the one for a flight's final state (at the outcome) reaches no
    # one and is a race in the live run as in the recorded one, so each of the two flights may lack it
    assert len(recorded) - 2 <= rep["streams"]["control/rotors"]["live"] <= len(recorded) and len(recorded) > 1000


def test_the_planner_and_controller_together_replay_exactly(two_flights, tmp_path):
    rep = replay_through(two_flights, ["planner", "controller"], tmp_path / "both.mcap", rate=0.0)
    assert rep["identical"] and rep["streams"]["plan/trajectory"] == {"recorded": 2, "live": 2, "identical": True, "first_difference": None}, rep


def test_a_planner_flying_the_pgnn_velocity_model_replays_exactly(tmp_path):
    """Its speed comes from the `pgnn` service, so the replay's pipeline runs one: without it the
    planner would wait for an answer, fall back to the fixed speed and plan another trajectory."""
    path = tmp_path / "pgnn.mcap"
    cfg = FlightConfig(scenario=Scenario(depth_m=3.0, gate_y_m=1.0), tracker="ev", seed=5, velocity_model="pgnn")
    with Pipeline(run_id="pgnnrec", perception=True, pgnn=True, record_path=str(path)) as p:
        assert p.fly(cfg).result.success
    (traj,) = [m.decoded() for m in read_messages(path) if stream_suffix(m.topic) == "plan/trajectory"]
    assert traj.velocity_model == "pgnn" and not traj.velocity_fallback
    rep = replay_through(path, ["planner"], tmp_path / "plan.mcap", rate=0.0)
    assert rep["identical"] and rep["difference"] == "" and rep["streams"]["plan/trajectory"]["live"] == 1, rep


def test_a_difference_exits_1_and_names_it(tmp_path):
    """The sample recording's planner flew other PgNN models than the shipped ones, so the live
    planner commits to another speed. A replay that ran and differs is a finding (1), not a usage
    error (2)."""
    sample = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"
    p = cli("replay", str(sample), "--through", "planner", "--rate", "0", "-o", str(tmp_path / "p.mcap"), cwd=REPO)
    assert p.returncode == 1, p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("evplanner: error:")]
    assert len(errors) == 1 and "plan/trajectory: 2 live vs 2 recorded, #0 differs in" in errors[0] and "v_pred_m_s" in errors[0], p.stderr
    assert "velocity_fallback" not in errors[0] and "no answer in time" not in p.stderr  # the pgnn service answered


def test_a_realtime_recording_is_refused_up_front_for_the_planner_and_controller(tmp_path):
    from evplanner.config import Clock
    from evplanner.io.recording import Recorder, run_metadata
    from evplanner.messages import Header, Reset, encode

    path = tmp_path / "rt.mcap"
    rec = Recorder(path, run_metadata("rt"))
    rec.write("evp/rt/ctl/reset", encode(Reset(header=Header(stamp_s=0.0, tick=0, source="fly"), run_id="rt", config=FlightConfig(), clock=Clock.REALTIME)))
    rec.finish()
    for service in ("planner", "controller"):
        out = tmp_path / f"{service}.mcap"
        p = cli("replay", str(path), "--through", service, "-o", str(out), cwd=REPO)
        assert p.returncode == 2 and p.stderr.count("\n") == 1 and "realtime flight" in p.stderr and "cannot be replayed exactly" in p.stderr, p.stderr
        assert not out.exists() and not out.with_name(out.name + ".part").exists()


def test_lockstep_order_keeps_flights_apart_when_reset_ids_repeat():
    """A second flight client counts its resets from 0 again: resets 0, 0, 1 are three flights, in
    the order filed (counting by a dict's length would stop at the repeat and merge two of them)."""
    from types import SimpleNamespace as NS

    from evplanner.io.replay import lockstep_order

    def msg(suffix, seq=0, flight=0, tick=0):
        header = NS(seq=seq, flight=flight, tick=tick)
        return NS(topic=f"evp/r/{suffix}", decoded=lambda: NS(header=header))

    plan = []
    for seq in (0, 0, 1):  # client A's flight 0, client B's flights 0 and 1
        plan.append((msg("ctl/reset", seq=seq), None))
        plan += [(msg("sim/state", flight=seq, tick=k), None) for k in (1, 0)]  # filed out of order
    order = lockstep_order(plan)
    assert [at for _, _, at in order] == [(0, -2), (0, 0), (0, 1), (1, -2), (1, 0), (1, 1), (2, -2), (2, 0), (2, 1)]
