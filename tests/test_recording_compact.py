"""What a recording keeps of the camera: every frame's pose and ground truth, images at a rate."""

import numpy as np
import pytest

from evplanner.dataflow.convert import depth_m_of, depth_mm, intensity_01, intensity_u8
from evplanner.errors import ConfigError
from evplanner.io.observers import FrameThinning
from evplanner.messages import Array, Box, CameraFrame, Header, decode, encode
from evplanner.world.camera import CameraParams, intrinsics


def _frame(k: int, depth: bool, flight: int = 0) -> CameraFrame:
    img = np.full((24, 32), 128, np.uint8)
    return CameraFrame(
        header=Header(stamp_s=k / 120, tick=2 * k, flight=flight), intensity=Array.of(img),
        depth_m=Array.of(np.full((24, 32), 4.0, np.float32)) if depth else None, intrinsics=intrinsics(CameraParams()),
        camera_pos_m=(2.0, 0.0, 1.5), camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0), gate_box=Box(1.0, 2.0, 3.0, 4.0), gate_fully_in_view=True,
    )


def _thin(thinning: FrameThinning, frames) -> list[CameraFrame]:
    return [decode(thinning(f, encode(f)), CameraFrame) for f in frames]


@pytest.mark.parametrize("rate_hz, images", [(10.0, 12), (30.0, 36), (None, 144), (0.0, 0)])
def test_frames_keep_ground_truth_always_images_at_the_rate_and_never_depth(rate_hz, images):
    frames = [_frame(k, depth=k % 4 == 0) for k in range(144)]  # 1.2 s at 120 Hz, depth at 30 Hz
    kept = _thin(FrameThinning(rate_hz), frames)
    assert len(kept) == 144 and all(f.depth_m is None for f in kept)
    assert [f.gate_box for f in kept] == [f.gate_box for f in frames] and [f.header for f in kept] == [f.header for f in frames]
    with_image = [i for i, f in enumerate(kept) if f.intensity is not None]
    assert len(with_image) == images
    if rate_hz:  # the first frame of each period, with its image bytes intact
        assert with_image[:2] == [0, round(120 / rate_hz)]
        np.testing.assert_array_equal(kept[0].intensity.numpy(), frames[0].intensity.numpy())


def test_a_frame_with_nothing_to_strip_keeps_its_bytes_and_each_flight_restarts_the_rate():
    thinning = FrameThinning(10.0)
    f = _frame(0, depth=False)
    payload = encode(f)
    assert thinning(f, payload) is payload
    again = _frame(0, depth=False, flight=1)
    assert decode(thinning(again, encode(again)), CameraFrame).intensity is not None
    with pytest.raises(ConfigError, match="frame-rate"):
        FrameThinning(-1.0)


def test_images_convert_losslessly_where_the_trackers_read_them():
    rng = np.random.default_rng(0)
    i = rng.random((24, 32))
    u8 = intensity_u8(i)
    assert u8.dtype == np.uint8 and np.abs(intensity_01(u8) - i).max() <= 0.5 / 255 + 1e-12
    d = np.where(rng.random((24, 32)) < 0.1, 0.0, rng.uniform(0.2, 10.0, (24, 32))).astype(np.float32)
    mm = depth_mm(d)
    assert mm.dtype == np.uint16 and np.all((mm == 0) == (d == 0))
    assert np.abs(depth_m_of(mm) - d).max() <= 0.0005 + 1e-6  # half a millimetre, below the sensor's 1 mm noise floor
    with pytest.raises(ValueError, match="uint16"):
        depth_mm(np.array([70.0]))
