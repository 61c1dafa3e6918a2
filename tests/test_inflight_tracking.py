"""`eval tracking --in-flight`: the trackers on an approach flight with whole-flight perception,
EV with ego-motion compensation against the same events without it (the paper's tracker)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.test_cli import invoke


def test_in_flight_ev_tracks_the_ring_with_compensation_and_loses_it_without(capsys):
    r = json.loads(invoke(capsys, "eval", "tracking", "--in-flight", "--depths", "4", "--json").stdout)
    (flight,) = r["flights"]
    assert flight["success"] and r["in_flight"]
    ev, depth = r["ev"], r["depth"]
    assert flight["ev"]["frames_flight"] >= 8 and flight["ev"]["frames_hover"] >= 8
    # Measured at 4 m (docs/inflight-tracking-2026-12-24.json): 0.913 / 0.904 in flight with compensation, 0.547 / 0.204 without, depth 0.974.
    assert ev["mean_iou"] >= 0.85 and ev["mean_iou_flight"] >= 0.8
    assert ev["mean_iou_flight_uncompensated"] < 0.4 and ev["mean_iou_uncompensated"] < 0.7
    assert ev["mean_iou_hover"] == pytest.approx(ev["mean_iou_hover_uncompensated"], abs=0.03)  # at rest the two agree
    assert depth["mean_iou"] >= 0.95


def test_in_flight_depths_outside_the_papers_range_are_refused(capsys):
    out = invoke(capsys, "eval", "tracking", "--in-flight", "--depths", "1.5,4", check=False)
    assert out.args and out.returncode == 2 and "each depth must be in 2..6 m" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    alone = invoke(capsys, "eval", "tracking", "--depths", "4", check=False)
    assert alone.returncode == 2 and "--depths needs --in-flight" in alone.stderr


def test_a_ring_too_close_to_fit_the_image_is_no_gate():
    """Below 2 r f / 240 px = 1.59 m the 2 m ring cannot fit the image's height: its box bounds an
    arc, and the box-fused EV tracker (the paper's, without compensation) says no gate rather
    than a centre that is a guess. (With compensation the circle fit on the ring's plane places
    the arc: `test_a_cut_ring_seen_by_a_pitched_camera_is_placed_by_the_circle_on_its_plane`.)"""
    from evplanner.dataflow.perception import EvTrackerCore
    from evplanner.experiments.flights import flight_config
    from evplanner.messages import EventBatch, Array
    from evplanner.events.emulator import empty_events
    from evplanner.messages import Header
    from evplanner.world.camera import CameraParams, intrinsics

    core = EvTrackerCore(flight_config(4.0, 0.0, 0.0, 0.8, 1, "ev", 3.0, "public_code", 0))
    level = (0.5, -0.5, 0.5, -0.5)  # looking along world +X
    msg = EventBatch(header=Header(stamp_s=1.0, tick=240), t_start_us=0, t_end_us=1, width_px=320, height_px=240, events=Array.of(empty_events()),
                     intrinsics=intrinsics(CameraParams()), camera_pos_m=(0.0, 0.0, 2.0), camera_quat_xyzw=level)
    limit = 2 * 1.0 * intrinsics(CameraParams()).fy / 240
    assert limit == pytest.approx(1.589, abs=1e-3)
    assert core._too_close(np.array([limit - 0.01, 0.3, 2.0]), msg)
    assert not core._too_close(np.array([limit + 0.01, 0.3, 2.0]), msg)
