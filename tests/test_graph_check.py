"""`check_graph`: the dataflow table is checked when it is built, and a bad one is refused with a
message that names the node or the stream."""

import pytest

from evplanner.dataflow import graph
from evplanner.dataflow.graph import Service, camera_tick, check_graph
from evplanner.errors import ConfigError
from evplanner.streams import STREAM, Stream
from evplanner.trackers import SENSOR_ROWS, TRACKER_ROWS


def _role(name: str, **changes) -> tuple[Service, ...]:
    from dataclasses import replace

    return tuple(replace(s, role=replace(s.role, **changes)) if s.name == name else s for s in graph.TABLE)


def test_the_shipped_table_passes_and_its_order_is_the_in_process_flights():
    order = check_graph(graph.TABLE)
    assert graph.DATAFLOW_ORDER == ("event_sensor", "depth_sensor", "frame_sensor", "tracker_ev", "tracker_depth", "tracker_frame", "planner", "controller")
    assert [n for n in order if n in graph.ROLES] == list(graph.DATAFLOW_ORDER)
    # Every tracker row is a node, read by the planner, the monitor and the viewer.
    for t in TRACKER_ROWS:
        assert graph.SERVICES[t.node].role.outputs == (t.output,)
        assert t.output in graph.ROLES["planner"].data and t.output in graph.SERVICES["monitor"].inputs and t.output in graph.SERVICES["viewer"].inputs
    assert {s.node for s in SENSOR_ROWS} <= set(graph.ROLES)


def test_an_input_that_no_node_puts_is_refused_naming_the_reader_and_the_stream():
    table = _with_service_inputs("monitor", ("ctl/reset", "sim/outcome", "plan/trajectory", "sensor/imu"))
    streams = {**STREAM, "sensor/imu": Stream("sensor/imu", object, 1024)}
    with pytest.raises(ConfigError, match=r"monitor reads 'sensor/imu', which no node puts and which is not declared external"):
        check_graph(table, streams)
    # `ctl/reset` is put by the flight client: declared external, so allowed.
    check_graph(_with_service_inputs("monitor", ("ctl/reset",)))
    with pytest.raises(ConfigError, match=r"sim reads 'ctl/reset', which no node puts"):
        check_graph(_with_service_inputs("monitor", ("ctl/reset",)), external=())


def _with_service_inputs(name: str, inputs: tuple[str, ...]) -> tuple[Service, ...]:
    from dataclasses import replace

    return tuple(replace(s, inputs=inputs) if s.name == name else s for s in graph.TABLE)


def test_a_dependency_on_no_node_is_refused_naming_both():
    table = _role("tracker_depth", depends_on=(("depth_sensr", camera_tick),))
    with pytest.raises(ConfigError, match=r"tracker_depth depends on 'depth_sensr', which is no node of the table"):
        check_graph(table)


def test_a_cycle_outside_the_sims_loop_is_refused_naming_its_nodes():
    # The planner reading the controller's commands: planner -> controller -> planner, not through the sim.
    table = _role("planner", data=(*graph.ROLES["planner"].data, "control/rotors"))
    with pytest.raises(ConfigError, match=r"a cycle outside lockstep's declared loop \(through sim\) among .*planner.*controller"):
        check_graph(table)
    # The controller's commands into the sim close the declared loop: allowed.
    assert "control/rotors" in graph.SERVICES["sim"].inputs


def test_a_stream_without_a_row_or_a_limit_is_refused_naming_it():
    streams = {k: v for k, v in STREAM.items() if k != "track/depth"}
    with pytest.raises(ConfigError, match=r"tracker_depth's stream 'track/depth' has no row with a payload limit"):
        check_graph(graph.TABLE, streams)
    unlimited = {**STREAM, "sensor/depth": STREAM["sensor/depth"]._replace(max_payload_bytes=None)}
    with pytest.raises(ConfigError, match=r"stream 'sensor/depth' has no row with a payload limit"):
        check_graph(graph.TABLE, unlimited)
