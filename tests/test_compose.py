"""The dataflow table is the one place the wiring lives: compose.yaml, the pipeline's services, the
service registry and every node's streams come from it."""

from pathlib import Path

import msgspec
import pytest

from evplanner.streams import STREAMS
from evplanner.dataflow.graph import ROLES, SERVICES, TABLE
from evplanner.runtime.pipeline import Pipeline
from evplanner.runtime.supervisor import compose_text, load_compose

REPO = Path(__file__).resolve().parents[1]


def test_the_checked_in_compose_file_is_the_tables():
    assert (REPO / "compose.yaml").read_text() == compose_text(), "compose.yaml drifted from the table: run `evplanner compose -o compose.yaml --force`"


def test_without_a_file_up_reads_the_tables_compose():
    """`evplanner up` with no -f and no ./compose.yaml (an installed package, any folder)."""
    assert load_compose(None) == load_compose(REPO / "compose.yaml")


def test_compose_runs_every_deployed_service_of_the_table_as_its_module():
    specs = {s.name: s for s in load_compose(REPO / "compose.yaml")}
    assert list(specs) == [s.name for s in TABLE if s.deployed]
    for s in TABLE:
        if s.deployed:
            cmd = specs[s.name].command
            assert cmd.startswith(f"python -m evplanner.services.{s.module} ") and s.main_module == f"evplanner.services.{s.module}"  # the service takes its niceness itself (tests/test_sched.py) and all(a in cmd for a in s.args + s.deploy_args)
            assert (specs[s.name].probe is not None) == s.probe
            assert s.name == "router" or specs[s.name].depends_on == {"router": "process_healthy"}
    assert "--split flight" in specs["recorder"].command


def test_every_table_stream_is_a_known_stream_and_every_module_exists():
    for s in TABLE:
        for kind, streams in s.streams.items():
            assert all(x in STREAMS for x in streams if kind != "raw"), (s.name, kind, streams)
        assert (REPO / "evplanner" / "services" / f"{s.module}.py").exists()  # what the wheel installs
        assert f"from evplanner.services.{s.module} import main" in (REPO / "services" / f"{s.module}.py").read_text()  # the checkout's shim
    assert set(ROLES) == {s.name for s in TABLE if s.role is not None}


def test_the_pipeline_and_the_service_registry_follow_the_table():
    p = Pipeline(perception=True, pgnn=True, record_path="x.mcap")
    loop = sorted((n, m, a) for n, m, a in p.services() if n in p.loop)
    assert loop == sorted((s.name, s.module, list(s.args)) for s in TABLE if s.name in p.loop)
    assert ("tracker_ev", "tracker", ["--kind", "ev"]) in loop and ("pgnn", "pgnn", []) in p.services()
    from evplanner.runtime.services import SPECS as REGISTRY

    spec = REGISTRY["recorder"]
    assert tuple(spec.raw) == SERVICES["recorder"].raw and tuple(spec.outputs) == SERVICES["recorder"].outputs
    assert tuple(REGISTRY["viewer"].inputs) == SERVICES["viewer"].inputs


@pytest.mark.parametrize("text, words", [
    ("processes: {a: {command: 3}}", "Expected `str`, got `int` - at `$.processes[...].command`"),
    ("processes: {a: {command: x, availability: {restart: sometimes}}}", "Invalid enum value 'sometimes'"),
    ("processes: {a: {command: x, depends_on: {b: {condition: process_healthy}}}}", "depends on unknown process 'b'"),
    ("services: {}", "missing required field `processes`"),
])
def test_a_bad_compose_file_is_one_clear_error(tmp_path, text, words):
    from evplanner.errors import ConfigError

    f = tmp_path / "c.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=None) as e:
        load_compose(f)
    assert words in str(e.value)


def test_every_module_of_the_table_has_a_spec_with_the_tables_streams():
    from evplanner.runtime.services import MODULES, SPECS

    for module in MODULES:
        spec = SPECS[module]
        entry = next(s for s in TABLE if s.name == spec.name)
        assert entry.module == module
        assert {k: tuple(getattr(spec, k)) for k in ("inputs", "latest", "outputs", "raw")} == {k: tuple(v) for k, v in entry.streams.items()}


def test_compose_only_writes_one_hosts_part_of_the_file(tmp_path):
    """`evplanner compose --only`: the compose file per host of docs/multihost.md (tests/test_netns.py flies on them)."""
    from evplanner.cli import main
    from evplanner.errors import ConfigError

    full = {s.name: s for s in load_compose(REPO / "compose.yaml")}
    groups = {"r": ["router"], "a": ["sim", "event_sensor", "depth_sensor", "frame_sensor"],
              "b": ["tracker_ev", "tracker_depth", "tracker_frame", "pgnn", "planner", "controller", "recorder", "monitor"]}
    seen = []
    for host, names in groups.items():
        path = tmp_path / f"{host}.yaml"
        assert main(["compose", "--only", ",".join(reversed(names)), "-o", str(path)]) == 0
        text = path.read_text()
        assert f"--only {','.join(names)}" in text and "docs/multihost.md" in text  # table order, whatever the flag's
        specs = load_compose(path)
        assert [s.name for s in specs] == names
        for s in specs:  # the full file's process, less the wait for a router that is on another host
            assert s.depends_on == {}
            assert s == msgspec.structs.replace(full[s.name], depends_on={})
            assert (s.probe is not None) == (s.name != "recorder") and (s.probe is None or "${EVP_ROUTER:-" in s.probe.command)
        seen += names
    assert sorted(seen) == sorted(full)
    both = load_compose_text(tmp_path, compose_text(["router", "sim"]))
    assert both["sim"].depends_on == {"router": "process_healthy"}  # with the router in the file, the wait stays
    for bad in (["simx"], []):
        with pytest.raises(ConfigError, match="no deployed service.*choose from router, sim"):
            compose_text(bad)
    assert main(["compose", "--only", "router,nope"]) == 2
    assert compose_text(None) == (REPO / "compose.yaml").read_text()


def load_compose_text(folder: Path, text: str) -> dict:
    path = folder / "x.yaml"
    path.write_text(text)
    return {s.name: s for s in load_compose(path)}
