"""Every process that publishes has its own source identity: two recorders of one run (`up`'s and
`evplanner record`) and two flight clients count their sequence numbers apart."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from evplanner.config import FlightConfig
from evplanner.io.recording import info, read_messages, sequence_gaps, service_of, stream_suffix
from evplanner.messages import decode, RecorderStatus
from evplanner.runtime.pipeline import Pipeline
from evplanner.scenario import Scenario

REPO = Path(__file__).resolve().parents[1]


def _statuses(path):
    return [decode(m.payload, RecorderStatus) for m in read_messages(path) if stream_suffix(m.topic) == "rec/status"]


def test_two_recorders_beside_one_live_pipeline_see_no_sequence_gaps(tmp_path):
    ours, theirs = tmp_path / "up.mcap", tmp_path / "record.mcap"
    cfg = FlightConfig(scenario=Scenario(depth_m=3.0), seed=2)
    with Pipeline(run_id="tworec", record_path=str(ours)) as p:
        rec = subprocess.Popen([sys.executable, "-m", "evplanner", "record", "--run", "tworec", "--connect", p.endpoint, "-o", str(theirs)],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            while not theirs.with_name(theirs.name + ".part").exists():
                assert rec.poll() is None and time.monotonic() < deadline, rec.stderr.read() if rec.poll() is not None else "record never opened its file"
                time.sleep(0.1)
            time.sleep(1.0)  # its subscriptions reach the router
            for seed in (2, 3):  # two flights: each recorder announces each reset on rec/status
                assert p.fly(FlightConfig(scenario=cfg.scenario, seed=seed)).result.success
        finally:
            rec.send_signal(signal.SIGINT)
            _, err = rec.communicate(timeout=60)
    assert rec.returncode in (0, 130, -signal.SIGINT), err
    assert "sequence gaps: 0" in err, err
    for path in (ours, theirs):
        summary = json.loads(info(path)["metadata"]["recorder_summary"]["summary"])
        assert summary["gaps"] == {} and sequence_gaps(read_messages(path)) == {}, (path, summary["gaps"])
        sources = {s.header.source for s in _statuses(path)}
        assert len(sources) == 2 and {service_of(s) for s in sources} == {"recorder"}, sources  # both recorders' statuses, apart
    # each recorder's statuses count on by one (its file, then each flight's reset) whatever the other sent
    # (a recorder started later sees the other's from its second on)
    for path in (ours, theirs):
        by_source: dict[str, list[int]] = {}
        for s in _statuses(path):
            by_source.setdefault(s.header.source, []).append(s.header.seq)
        assert all(seqs == list(range(seqs[0], seqs[0] + len(seqs))) for seqs in by_source.values()), by_source
        assert sorted(len(v) for v in by_source.values())[-1] == 3


def test_two_flight_clients_on_one_pipeline_publish_as_two_sources(tmp_path):
    from evplanner.runtime.pipeline import client_node

    with Pipeline(run_id="twofly") as p:
        a, b = client_node("twofly", [p.endpoint]), client_node("twofly", [p.endpoint])
        try:
            assert a.source != b.source and service_of(a.source) == service_of(b.source) == "fly"
        finally:
            a.close()
            b.close()


def test_the_same_message_again_is_no_gap_for_the_recorder_either(tmp_path):
    """A replay sends a reset again, as recorded, until it is acknowledged: the recorder's own
    summary, like `sequence_gaps`, counts a repeated seq as no gap, and a skipped one as a gap."""
    from evplanner.io.recording import Recorder, run_metadata
    from evplanner.messages import Header, Reset, encode

    rec = Recorder(tmp_path / "again.mcap", run_metadata("again"))
    reset = encode(Reset(header=Header(stamp_s=0.0, tick=0, seq=0, source="fly"), run_id="again", config=FlightConfig()))
    for payload in (reset, reset, encode(Reset(header=Header(stamp_s=0.0, tick=0, seq=1, source="fly"), run_id="again", config=FlightConfig()))):
        rec.write("evp/again/ctl/reset", payload)
    rec.write("evp/again/ctl/reset", encode(Reset(header=Header(stamp_s=0.0, tick=0, seq=5, source="fly"), run_id="again", config=FlightConfig())))
    assert rec.finish()["gaps"] == {"evp/again/ctl/reset from fly": [(1, 5)]}  # a real gap still counts
    assert sequence_gaps(read_messages(tmp_path / "again.mcap")) == {"evp/again/ctl/reset from fly": [(1, 5)]}
