"""The energy sweep behind the PgNN's dataset: rest-to-rest minimum-jerk flights over depths x
speeds, flown in-process by the sim and the controller (`track_path`), then fitted per depth
(`evplanner.pgnn.dataset`, which stays free of the flying so the model never imports the sim)."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp

import msgspec
import numpy as np

from evplanner.pgnn.dataset import Dataset, Sample, SweepParams, fit_all


def fly_sample(depth_m: float, speed_m_s: float, params: SweepParams, base=None) -> Sample:
    """One sample; `base` (a `FlightConfig`, default the default one): the drone, gains and so on
    to fly it with (the tests perturb the drone to show what the cross-machine rule tolerates)."""
    from evplanner.dataflow.flight import FlightConfig, track_path
    from evplanner.energy.params import energy_set
    from evplanner.trajectory.path import minimum_jerk_path

    cfg = msgspec.structs.replace(base or FlightConfig(), energy=energy_set(params.energy_set), seed=params.seed)
    start = np.array([depth_m, 0.0, 1.5])
    end = start + np.array([-depth_m, 0.0, 0.0])  # along the nose (yaw pi faces -x)
    t_traj = depth_m / speed_m_s
    path = minimum_jerk_path(np.stack([start, end]), [t_traj])
    cfg = msgspec.structs.replace(cfg, max_sim_time_s=params.hover_before_s + t_traj + 1.0)
    r = track_path(cfg, path, hover_before_s=params.hover_before_s)
    ok = r.saturated_fraction <= params.max_saturated_fraction and r.max_position_error_m <= params.max_error_m and not r.contacts
    return Sample(depth_m, speed_m_s, t_traj, r.flown_energy_j, r.model_energy_j, r.max_position_error_m, r.saturated_fraction, ok)


def _fly_many(jobs: list[tuple[float, float]], params: SweepParams) -> list[Sample]:
    return [fly_sample(d, v, params) for d, v in jobs]


def sweep(params: SweepParams = SweepParams(), workers: int = 2, progress: bool = False) -> Dataset:
    from tqdm import tqdm

    jobs = [(d, v) for d in params.depths_m for v in params.speeds_m_s]
    chunks = [jobs[i::max(1, workers) * 4] for i in range(max(1, workers) * 4)]
    samples: list[Sample] = []
    with tqdm(total=len(jobs), desc="energy sweep (physics, lockstep)", unit="flight", disable=not progress) as bar:
        if workers <= 1:
            for d, v in jobs:
                samples.append(fly_sample(d, v, params))
                bar.update()
        else:
            with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                for f in cf.as_completed([pool.submit(_fly_many, c, params) for c in chunks if c]):
                    done = f.result()
                    samples += done
                    bar.update(len(done))
    samples.sort(key=lambda s: (s.depth_m, s.speed_m_s))
    from evplanner.machine import record

    return Dataset(params, samples, fit_all(samples), machine=record())
