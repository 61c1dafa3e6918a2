import os
import signal

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)  # the same examples every run: CI is deterministic
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (`--dist loadgroup`), the tests that share an expensive fixture run on
    one worker, so it is built once: every test of the session's `up` together, and the tests of a
    module that share one of its module-scoped fixtures (a flight, a recording, a sweep) together."""
    if hasattr(config, "workerinput"):  # a worker: the slow tests first, so that none is left to run alone at the end
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)
    for item in items:
        defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        if "up" in item.fixturenames:
            item.add_marker(pytest.mark.xdist_group("up"))
        elif any(d[-1].scope == "session" and d[-1].baseid for d in defs.values()):
            item.add_marker(pytest.mark.xdist_group("session-fixtures"))
        elif any(d[-1].scope == "module" for d in defs.values()):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(scope="session")
def paper_table_results():
    """Every oracle flight of the paper's start configurations (flown once per test session)."""
    from evplanner.dataflow.flight import FlightConfig, fly_in_process
    from evplanner.scenario import paper_scenarios

    return [(name, sc, fly_in_process(FlightConfig(scenario=sc))) for name, sc in paper_scenarios()]


@pytest.fixture()
def router():
    """A bare Zenoh router on a free loopback port (its endpoint)."""
    from evplanner.bus.router import free_loopback_endpoint, open_router

    ep = free_loopback_endpoint()
    session = open_router([ep])
    yield ep
    session.close()


@pytest.fixture(scope="session")
def up(tmp_path_factory):
    """`evplanner up` of the checked-in compose.yaml on a private port and run id
    (`runtime.soak.UpPipeline`), shared by the session: its start takes about a minute on a
    loaded 2-core machine (torch in two services, eleven processes). Tests that kill its
    processes must leave it flying (the supervisor restarts them; `up.wait_ready()`)."""
    from helpers import pids_of_run

    from evplanner.runtime.soak import UpPipeline

    pipeline = UpPipeline(tmp_path_factory.mktemp("up"), run_id=f"up{os.getpid()}")
    try:
        with pipeline:
            yield pipeline
    finally:
        for pid in pids_of_run(pipeline.run_id):
            os.kill(pid, signal.SIGKILL)
