"""`make demo`'s job (`evplanner demo --record --rrd`), end to end: both flights succeed, the files
are what their tools open, and the figures the README prints are this code's (to the printed
digits; across machines a lockstep flight agrees to ~1e-9, far inside that)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _readme_lines() -> dict[str, dict[str, float]]:
    text = (REPO / "README.md").read_text()
    block = text[text.index("`make demo` (`evplanner demo --record --rrd`)"):]
    block = block[block.index("```") + 3:]
    block = block[:block.index("```")]
    out = {}
    for tracker in ("ev", "depth"):
        line = next(ln for ln in block.splitlines() if ln.strip().startswith(f"{tracker} SUCCESS"))
        num = lambda key: float(re.search(key + r"=([0-9.]+)", line).group(1))  # noqa: E731
        out[tracker] = {"energy_j": num("energy"), "hover_energy_j": float(re.search(r"hover ([0-9.]+) J", line).group(1)),
                        "hover_time_s": num("hover"), "detections_used": int(re.search(r"\((\d+) detections\)", line).group(1)),
                        "min_clearance_m": num("clearance"), "t_traj_s": num("t_traj")}
    return out


@pytest.mark.slow
def test_the_demo_flies_both_records_both_and_prints_the_readmes_figures(tmp_path):
    p = subprocess.run([sys.executable, "-m", "evplanner", "demo", "--record", "d.mcap", "--rrd", "d.rrd", "--json"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert (tmp_path / "d.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n" and (tmp_path / "d.rrd").read_bytes()[:4] == b"RRF2"
    assert report["world"] != report["scenario"]  # the seed's run variation: the world flown is not the nominal one
    for tracker, want in _readme_lines().items():
        got = report["flights"][tracker]
        assert got["success"] and got["clock"] == "lockstep"
        for key, value in want.items():
            places = 0 if isinstance(value, int) else len(str(value).split(".")[1])
            assert round(got[key], places) == pytest.approx(value, abs=10 ** -places * 0.51), (tracker, key)
