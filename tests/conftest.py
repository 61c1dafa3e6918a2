import os

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def paper_table_results():
    """Every oracle flight of the paper's start configurations (flown once per test session)."""
    from evplanner.dataflow.flight import FlightConfig, fly_in_process
    from evplanner.scenario import paper_scenarios

    return [(name, sc, fly_in_process(FlightConfig(scenario=sc))) for name, sc in paper_scenarios()]
