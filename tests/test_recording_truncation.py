"""A recording that ends early (a killed writer, a partial copy): what reads it says so."""

import json
from pathlib import Path

from evplanner.experiments.retrack import retrack
from evplanner.io.recording import read_messages
from helpers import cli

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"


def _cut(tmp_path, fraction: float) -> Path:
    data = SAMPLE.read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def test_read_messages_says_where_a_tolerated_file_ended(tmp_path):
    cut, truncated = _cut(tmp_path, 0.6), []
    n = sum(1 for _ in read_messages(cut, tolerate_truncation=True, truncated=truncated))
    assert len(truncated) == 1 and truncated[0].messages == n > 0 and truncated[0].size_bytes == cut.stat().st_size
    whole = []
    assert sum(1 for _ in read_messages(SAMPLE, tolerate_truncation=True, truncated=whole)) > n and whole == []


def test_retrack_on_a_truncated_file_scores_what_it_read_warns_and_exits_2(tmp_path):
    cut = _cut(tmp_path, 0.6)
    p = cli("retrack", str(cut), cwd=REPO)
    assert p.returncode == 2, p.stderr
    assert "flight 0 (ev)" in p.stdout  # what was read is still scored and printed
    warnings = [line for line in p.stderr.splitlines() if line.startswith("evplanner: warning:")]
    n = sum(1 for _ in read_messages(cut, tolerate_truncation=True))
    assert len(warnings) == 1 and "ended early" in warnings[0] and f"the {n} complete messages" in warnings[0] and "evplanner recover" in warnings[0], p.stderr
    j = cli("retrack", str(cut), "--json", cwd=REPO)
    assert j.returncode == 2 and json.loads(j.stdout)["complete"] is False
    whole = retrack(SAMPLE)
    assert whole["complete"] is True and whole["warnings"] == []
