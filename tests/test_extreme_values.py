"""Structurally valid messages with extreme values (NaN, inf, negative and huge
numbers, huge claimed sizes) on every key, through a node's decode path and into the node core
that reads the key. Each is handled or refused with a reason (`BadMessage`, or dropped and
counted by the node): never another exception, never an allocation sized by the message."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evplanner.bus import Node
from evplanner.config import FlightConfig
from evplanner.errors import BadMessage
from evplanner.events.emulator import EVENT_DTYPE
from evplanner.messages import (
    Ack, Array, CameraFrame, DepthFrame, Detection, DroneStateMsg, EventBatch, Header, IntensityFrame, Outcome, RecorderStatus, Reset,
    RotorCommand, SimState, Trajectory, encode,
)
from evplanner.streams import STREAMS
from evplanner.world.camera import Box, intrinsics

EXTREME = st.sampled_from([math.nan, math.inf, -math.inf, -1e300, 1e300, -1.0, 0.0, 5e-324, 1e-300, 1e18])
FLOAT = st.one_of(EXTREME, st.floats(allow_nan=True, allow_infinity=True))
INT = st.sampled_from([-(2**63), -1, 0, 1, 2**31, 2**62, 2**63 - 1])
CFG = FlightConfig(tracker="ev")
K = intrinsics(CFG.camera)
H, W = CFG.camera.height_px, CFG.camera.width_px


def _header(f, i) -> Header:
    return Header(stamp_s=f, tick=i, flight=0, source_stamp_s=f)


def _array(dtype, shape, data: bytes) -> Array:
    return Array(np.dtype(dtype).str if not isinstance(dtype, np.dtype) or dtype.fields is None else Array.of(np.zeros(0, dtype)).dtype, shape, memoryview(data))


@st.composite
def messages(draw):
    """(stream, message) for every stream, its numbers drawn from the extremes."""
    f = lambda: draw(FLOAT)  # noqa: E731
    i = lambda: draw(INT)  # noqa: E731
    v3 = lambda: (f(), f(), f())  # noqa: E731
    stream = draw(st.sampled_from(sorted(STREAMS)))
    h = _header(f(), i())
    huge = draw(st.sampled_from([[10**12], [2**40, 2**40], [H, W], [0], [H * W * 1000]]))
    small = draw(st.sampled_from([b"", b"\x00" * 16, b"\x01" * (H * W * 2)]))
    box = Box(f(), f(), f(), f())
    if stream == "sim/state":
        d = DroneStateMsg(pos_m=v3(), quat_xyzw=(f(), f(), f(), f()), vel_m_s=v3(), omega_body_rad_s=v3(), rotor_speed_rad_s=[f()] * draw(st.integers(0, 6)),
                          rotor_accel_rad_s2=[f()] * 4)
        msg = SimState(header=h, drone=d, gate_y_m=f(), gate_vy_m_s=f(), energy_j=f(), power_w=f(), phase="hover")
    elif stream == "sim/frame":
        valid = draw(st.booleans())
        intensity = Array.of(np.full((H, W), draw(st.integers(0, 255)), np.uint8)) if valid else Array("|u1", huge, memoryview(small))
        if valid:
            with np.errstate(over="ignore"):  # an extreme float64 becomes +-inf as float32: the value meant
                depth = Array.of(np.full((H, W), f(), np.float32))
        else:
            depth = Array("<f4", huge, memoryview(small))
        msg = CameraFrame(header=h, intensity=intensity, depth_m=depth, intrinsics=K,
                          camera_pos_m=v3(), camera_quat_xyzw=(f(), f(), f(), f()), gate_box=box)
    elif stream == "sim/outcome":
        msg = Outcome(header=h, run_id="x", rtf=f(), aborted=True, reason="r")
    elif stream == "control/rotors":
        msg = RotorCommand(header=h, omega_cmd_rad_s=[f()] * draw(st.integers(0, 6)), saturated=False, trajectory_seq=i())
    elif stream == "plan/trajectory":
        n = draw(st.integers(0, 3))
        msg = Trajectory(header=h, t0_s=f(), durations_s=[f()] * n, coeffs=[[[f()] * 3] * 6] * n, t_traj_s=f(), t_traj_nominal_s=f(), t_traj_lengthened=False,
                         gate_point_m=v3(), stop_point_m=v3(), max_rotor_thrust_fraction=f())
    elif stream == "ctl/reset":
        msg = Reset(header=h, run_id="x", config=CFG)
    elif stream == "ctl/ack":
        msg = Ack(header=h, service="s", reset_seq=i(), published={"sim/state": i()})
    elif stream.startswith("track/"):
        msg = Detection(header=h, tracker=stream.split("/")[1], box=box, centre_px=(f(), f()), position_m=v3(), gate_y_m=f(), confidence=f())
    elif stream == "sensor/events":
        ev = np.zeros(draw(st.integers(0, 5)), EVENT_DTYPE)
        ev["x"], ev["y"] = draw(st.sampled_from([-1, 0, W - 1, W, 32767])), draw(st.sampled_from([-32768, 0, H - 1, H]))
        ev["t"] = draw(st.sampled_from([-(2**62), 0, 1, 2**62]))
        events = Array.of(ev) if draw(st.booleans()) else Array(Array.of(ev).dtype, huge, memoryview(small))
        msg = EventBatch(header=h, t_start_us=i(), t_end_us=i(), width_px=draw(st.sampled_from([W, -1, 0, 2**40])), height_px=H, events=events,
                         intrinsics=K, camera_pos_m=v3(), camera_quat_xyzw=(f(), f(), f(), f()))
    elif stream == "sensor/depth":
        mm = Array.of(np.full((H, W), draw(st.sampled_from([0, 1, 65535])), np.uint16)) if draw(st.booleans()) else Array("<u2", huge, memoryview(small))
        msg = DepthFrame(header=h, depth_mm=mm, intrinsics=K, camera_pos_m=v3(), camera_quat_xyzw=(f(), f(), f(), f()))
    elif stream == "sensor/intensity":
        img = Array.of(np.full((H, W), draw(st.sampled_from([0, 1, 255])), np.uint8)) if draw(st.booleans()) else Array("|u1", huge, memoryview(small))
        msg = IntensityFrame(header=h, image_u8=img, intrinsics=K, camera_pos_m=v3(), camera_quat_xyzw=(f(), f(), f(), f()))
    else:
        msg = RecorderStatus(header=h, path="p", flight=i(), flight_index=i())
    return stream, msg


_CORES: dict = {}


def _core(name):
    from evplanner.dataflow.graph import ROLES

    if name not in _CORES:
        from evplanner.config import Clock

        _CORES[name] = ROLES[name].make(CFG, Clock.LOCKSTEP)
    return _CORES[name]


def _readers() -> dict[str, list[str]]:
    """Every lockstep node that handles a stream, from the table (so a new camera's nodes get it too)."""
    from evplanner.dataflow.graph import ROLES

    return {stream: [name for name, role in ROLES.items() if stream in role.data] for stream in STREAMS}


READERS = _readers()
assert READERS["sensor/intensity"] == ["tracker_frame"] and "frame_sensor" in READERS["sim/frame"]


@pytest.fixture(scope="module")
def node():
    n = Node("x", "extreme", inputs=list(STREAMS))  # never opened: its decode path only
    yield n


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(messages())
def test_extreme_values_on_every_key_are_handled_or_refused_with_a_reason(node, sm):
    stream, msg = sm
    payload = encode(msg)
    ev = node._decode(stream, f"evp/extreme/{stream}", payload)
    if ev is None:
        assert node.dropped[f"evp/extreme/{stream}"] >= 1  # refused: counted (and logged with the key)
        return
    for name in READERS.get(stream, []):
        core = _core(name)
        try:
            out = core.handle(ev.msg)
        except BadMessage as e:
            assert str(e)  # refused with a reason
            continue
        assert isinstance(out, list)
        for s, m in out:  # what a core publishes from it is itself a valid message of its stream
            assert s in STREAMS and isinstance(m, STREAMS[s])
            assert len(encode(m)) < 64 * 1024 * 1024
