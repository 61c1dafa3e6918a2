"""Small helpers the process-level tests share."""

import contextlib
from pathlib import Path


def pids_of_run(run: str) -> list[int]:
    """Every process whose command line names `--run RUN` (to find orphans and clean up)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if f"--run {run}" in cmd:
                pids.append(int(d.name))
    return pids


def hover_detections(cfg, frames) -> list:
    """Every detection both trackers of `cfg` make on a hover's camera `frames`: the sensor and
    tracker cores fed in the dataflow's order (depth frames also reach the EV tracker's fusion)."""
    from evplanner.dataflow.perception import EvTrackerCore, EventSensorCore, ImageSensorCore, ImageTrackerCore
    from evplanner.trackers import SENSOR, TRACKER

    sensor, depth, ev, dt = EventSensorCore(cfg), ImageSensorCore(cfg, SENSOR["depth"]), EvTrackerCore(cfg), ImageTrackerCore(cfg, "lockstep", TRACKER["depth"])
    dets = []
    for f in frames:
        for _, d in depth.handle(f):
            ev.handle(d)
            dets += [m for _, m in dt.handle(d)]
        for _, b in sensor.handle(f):
            dets += [m for _, m in ev.handle(b)]
    return dets


def hover_camera_frames(config, n: int) -> list:
    """The first `n` camera frames of a hovering flight (no planner: it never commits)."""
    from evplanner.dataflow.controller import ControllerCore
    from evplanner.dataflow.sim import SimCore

    sim, ctrl, out = SimCore(config), ControllerCore(config), []
    try:
        while len(out) < n:
            if sim.renders_now():
                out.append(sim.frame())
            sim.step(ctrl.on_state(sim.state()))
    finally:
        sim.close()
    return out


@contextlib.contextmanager
def services_in_threads(names, run: str, endpoint: str):
    """The deployed services `names` (their specs and serve loops, as `Pipeline` runs them in
    threads) on a router the test runs itself, e.g. a secured one; yields their nodes, stopped
    and closed after."""
    import threading

    from evplanner.runtime.services import SPECS

    nodes = []
    try:
        for name in names:
            spec = SPECS[name]
            options = spec.parser().parse_args(["--run", run, "--connect", endpoint])
            spec = spec.resolved(options)
            if spec.prepare is not None:
                spec.prepare()
            node = spec.node(run, [endpoint]).open()
            th = threading.Thread(target=spec.serve, args=(node, options), daemon=True)
            th.start()
            nodes.append((node, th))
        yield [node for node, _ in nodes]
    finally:
        for node, _ in nodes:
            node.stop()
        for node, th in nodes:
            th.join(10)
            node.close()


def cli(*args, cwd=None, env=None):
    """`evplanner ARGS` run in this process through the console entry's own `main`, as a
    subprocess.CompletedProcess: its exit code and what it printed, on stdout and stderr, with what
    a process of its own would also print there (Python warnings, and log records of WARNING and
    over, which such a process prints through logging's last resort). `cwd` and `env` (set, or
    None to unset) apply for the call only. For commands that neither catch a signal nor need a
    fresh interpreter: starting one costs about 0.5 s of CPU, 2 s with torch."""
    import io
    import logging
    import os
    import subprocess
    import sys
    import warnings

    from evplanner.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    saved_env, saved_cwd = dict(os.environ), os.getcwd()
    handler = logging.StreamHandler(err)
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    try:
        for k, v in (env or {}).items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if cwd is not None:
            os.chdir(cwd)
        root.addHandler(handler)
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            warnings.simplefilter("default")
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
                warnings.simplefilter("ignore", category)  # as Python's own defaults, outside __main__
            try:
                rc = main(argv)
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            for w in caught:
                err.write(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line))
    finally:
        root.removeHandler(handler)
        os.chdir(saved_cwd)
        os.environ.clear()
        os.environ.update(saved_env)
    return subprocess.CompletedProcess(["evplanner", *argv], rc, out.getvalue(), err.getvalue())
