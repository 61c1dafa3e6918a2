"""`evplanner report results/ -o docs/results.md --force`: the experiments' results beside the paper's.

Written from the committed results alone (`results/<experiment>/experiment.json`, `flights.jsonl`
and `sweeps.jsonl`), with no clock and no randomness: the same results give the same Markdown,
byte for byte. Each known experiment has its section; a folder with another experiment gets a
generic one (success and energy by part and tracker). An unfinished sweep is reported as far as
it got, and says so.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import msgspec
import numpy as np

from evplanner.errors import ConfigError
from evplanner.machine import describe
from evplanner.experiments.paper import (
    PAPER_ABLATION_RATIO, PAPER_ENERGY_RATIO, PAPER_EXTRA_PERCEPTION_S, PAPER_HOVER_POWER_W, PAPER_SUCCESS,
)
from evplanner.experiments.sweep import SETTINGS, Experiment, done_flights
from evplanner.planner.estimate import student_t_quantile
from evplanner.planner.reaction import absorbed
from evplanner.safepath import atomic_output
from evplanner.trackers import ORACLE, PERCEIVING, TRACKER_ROWS, TRACKERS as FLOWN_MODES

ORDER = ("paper-table", "energy", "ablation", "tracking", "commit-rule", "latency", "stress", "maneuver")
TRACKERS = (*FLOWN_MODES, "best", "limit")
LABEL = {ORACLE: "oracle", **{t.mode: t.label for t in TRACKER_ROWS}, "best": "best known flight", "limit": "centre-crossing speed search"}
SHORT = {**LABEL, "best": "best", "limit": "centre-crossing"}
"""Column and ratio names (`EV / best`)."""
COLOUR = {ORACLE: "tab:grey", **{t.mode: t.colour_hex for t in TRACKER_ROWS}, "best": "tab:green", "limit": "tab:olive"}
REFERENCES = ("best", "limit")
"""The reference rows a flight's energy is measured against, the better first: `best`, the best
known flight (optimal control, `experiments/best.py`), and the legacy `limit` rows of older
results, a search of the nominal speed of a centre-crossing path, which ordinary flights beat
(neither is a limit: a limit is a value nothing flown beats)."""
GOAL_EV_OVER_BEST = 1.1
"""EV's energy over the best known flight's, goal: the mean at most this."""


def _reference(rows) -> str | None:
    """Which reference these rows have: `best` if any, else the legacy `limit`, else None."""
    trackers = {r["tracker"] for r in rows}
    return next((t for t in REFERENCES if t in trackers), None)


LEGACY_NAMES = {"the physical limit": "the centre-crossing speed search", "physical limit": "centre-crossing speed search"}
"""Names a result file may use for what it is not (a limit is a value nothing flown beats), read as these."""


def _renamed(text: str) -> str:
    for old, new in LEGACY_NAMES.items():
        text = text.replace(old, new)
    return text


def latency_mode(row: dict) -> str:
    """The latency mode a row was flown with (a row that does not record it: `model`)."""
    return str(row.get("latency_mode") or row.get("latency") or "model")


def _how(rows) -> str:
    """The commit rule(s) and latency mode(s) of the flights among `rows` (references excluded)."""
    flown = [r for r in rows if r["tracker"] not in REFERENCES and r.get("measure", "flight") == "flight"]
    rules = "/".join(sorted({str(r["commit_rule"]) for r in flown})) or "–"
    modes = "/".join(sorted({latency_mode(r) for r in flown})) or "–"
    return f"{rules} rule, {modes} latency"


def goal(xs: list[float], at_most: float) -> str:
    """A goal on the mean, computed (1.1002 is not <= 1.1), with the count of flights above it."""
    if not xs:
        return f"goal ≤ {at_most:g}: no flights"
    met = _mean(xs) <= at_most
    return f"goal ≤ {at_most:g} {'met' if met else 'not met'}; {sum(x > at_most for x in xs)} of {len(xs)} flights above it"


class Results(msgspec.Struct):
    name: str
    experiment: Experiment
    rows: list[dict]
    """The finished flights, in the experiment's order (each with its `part` and `run`)."""
    expected: int
    sweeps: list[dict]


def load_results(root: str | Path) -> dict[str, Results]:
    """Every experiment folder under `root` (one with an `experiment.json`), by name."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder of results")
    out = {}
    for spec in sorted(root.glob("*/experiment.json")):
        folder = spec.parent
        try:
            exp = msgspec.json.decode(spec.read_bytes(), type=Experiment)
        except msgspec.DecodeError as e:
            raise ConfigError(f"{spec}: not an experiment ({e})") from None
        done = done_flights(folder / "flights.jsonl")
        flights = exp.flights(_flown_defaults(exp, list(done.values())))
        rows = [{**done[f["id"]], "part": f["part"], "run": f["run"]} for f in flights if f["id"] in done]
        sweeps_path = folder / "sweeps.jsonl"
        sweeps = _json_lines(sweeps_path)
        out[exp.name] = Results(exp.name, exp, rows, len(flights), sweeps)
    if not out:
        raise ConfigError(f"{root}: no experiment results (no */experiment.json)")
    return out


START_KEYS = ("depth_m", "drone_y_m", "gate_y_m", "gate_direction")
"""What a `cell` or `start` setting sets (`sweep.start_of`)."""


def _flown_defaults(exp: Experiment, rows: list[dict]) -> dict | None:
    """The settings' defaults the rows were flown with: a setting that neither the experiment nor
    a row's part sets is the default of its day, which a later change of `SETTINGS` (the
    latency mode, the commit rule) must not orphan. Only the settings the rows have (a newer
    setting is not in an older flight's id). None: no rows, today's defaults."""
    if not rows:
        return None
    parts = {p.name: p for p in exp.parts}
    out: dict = {}
    for k in SETTINGS:
        for r in rows:
            p = parts.get(r.get("part", ""))
            if p is None or k not in r:
                continue
            chosen = {**exp.fixed, **p.fixed, **p.grid}
            if k in chosen or (k in START_KEYS and ("cell" in chosen or "start" in chosen)):
                continue
            out[k] = r[k]
            break
        else:
            if any(k in r for r in rows):
                out[k] = SETTINGS[k]
    return out


def _json_lines(path: Path) -> list[dict]:
    """A JSON-lines file's records (a torn last line, from a sweep killed while writing, is skipped)."""
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


# --- numbers -------------------------------------------------------------------------------------

def _vals(rows, key) -> list[float]:
    return [float(r[key]) for r in rows if r.get(key) is not None and math.isfinite(float(r[key]))]


def _mean(xs) -> float:
    return math.fsum(xs) / len(xs) if len(xs) else math.nan  # correctly rounded: the same on every CPU (NumPy's SIMD sums are not)


def _sd(xs) -> float:
    if len(xs) < 2:
        return math.nan
    m = _mean(xs)
    return math.sqrt(math.fsum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _line(xs, ys) -> tuple[float, float]:
    """Least-squares slope and intercept, in exactly rounded sums (no LAPACK: the same on every CPU)."""
    mx, my = _mean(xs), _mean(ys)
    slope = math.fsum((x - mx) * (y - my) for x, y in zip(xs, ys)) / math.fsum((x - mx) ** 2 for x in xs)
    return slope, my - slope * mx


def _ci95(xs) -> tuple[float, float]:
    """The mean's 95 % interval (Student's t)."""
    n = len(xs)
    if n < 2:
        return (math.nan, math.nan)
    h = student_t_quantile(0.975, n - 1) * _sd(xs) / math.sqrt(n)
    return (_mean(xs) - h, _mean(xs) + h)


def _interval(xs, nd: int = 3, scale: float = 1.0) -> str:
    lo, hi = _ci95(xs)
    return "–" if not (math.isfinite(lo) and math.isfinite(hi)) else f"{scale * lo:.{nd}f} – {scale * hi:.{nd}f}"


def _f(x, nd: int = 1, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{nd}f}{unit}"


def _ms(xs, nd: int = 1) -> str:
    """mean ± sd."""
    return "–" if not len(xs) else f"{_mean(xs):.{nd}f} ± {_f(_sd(xs), nd)}"


def _rate(rows) -> float:
    return sum(bool(r["success"]) for r in rows) / len(rows) if rows else math.nan


def _group(rows, *keys) -> dict:
    g: dict = defaultdict(list)
    for r in rows:
        g[tuple(r[k] for k in keys) if len(keys) > 1 else r[keys[0]]].append(r)
    return g


def flight_fingerprint(r: dict) -> tuple:
    """What tells two flights apart: two rows with the same fingerprint flew the same flight (to
    9 significant digits), whatever their run or seed, and count as one independent unit."""
    def sig(x):
        return None if x is None else f"{float(x):.8e}"

    return (r.get("tracker"), bool(r.get("success")), sig(r.get("energy_j")), sig(r.get("t_traj_s")), sig(r.get("hover_time_s")))


def _distinct(rows) -> int:
    """How many different flights stand behind `rows` (see `flight_fingerprint`)."""
    return len({(r.get("start") or r.get("cell"), flight_fingerprint(r)) for r in rows})


def _pairs(rows, a: dict, b: dict, key: str = "energy_j", both_succeed: bool = True) -> list[float]:
    """Ratios row(a)/row(b) of flights with the same start and run (the same variant and seed),
    `a` and `b` the settings that tell them apart. A pair whose two flights are those of an earlier
    pair of the same start (the same flights flown again under another seed) is left out: each
    ratio is one independent unit, and intervals are computed over those."""
    def match(r, s):
        return all(r[k] == v for k, v in s.items())

    start = ("start", "cell", "depth_m", "drone_y_m", "gate_y_m", "gate_direction", "gate_speed_m_s", "run")
    index = {tuple(r.get(k) for k in start): r for r in rows if match(r, b)}
    out, seen = [], set()
    for r in rows:
        if not match(r, a):
            continue
        where = tuple(r.get(k) for k in start)
        o = index.get(where)
        if o is None or (both_succeed and not (r["success"] and o["success"])) or not o[key]:
            continue
        unit = (where[:-1], flight_fingerprint(r), flight_fingerprint(o))
        if unit in seen:
            continue
        seen.add(unit)
        out.append(float(r[key]) / float(o[key]))
    return out


def _table(head: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|", *("| " + " | ".join(row) + " |" for row in body), ""]


def _failures(rows) -> str:
    bad = [r for r in rows if not r["success"]]
    if not bad:
        return "none"
    causes = {"collided": sum(bool(r["collided"]) for r in bad), "timed out": sum(bool(r["timed_out"]) for r in bad),
              "crossed outside the ring": sum(not r["collided"] and not r["timed_out"] and not r["crossed_inside"] for r in bad)}
    return ", ".join(f"{n} {c}" for c, n in causes.items() if n) or f"{len(bad)} other"


# --- sections ------------------------------------------------------------------------------------

class Report:
    """The Markdown lines and the figures of one report; `headline` gathers the figures the
    summary at the top shows."""

    def __init__(self, results: dict[str, Results], fig_dir: Path, fig_prefix: str):
        self.results, self.fig_dir, self.fig_prefix = results, fig_dir, fig_prefix
        self.lines: list[str] = []
        self.headline: list[list[str]] = []
        self.discrepancies: list[str] = []
        self.figures: list[Path] = []

    def figure(self, fig, name: str) -> str:
        from evplanner.experiments.plots import save_figure

        path = self.fig_dir / f"{name}.png"
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        save_figure(fig, str(path))
        self.figures.append(path)
        return f"![{name}]({self.fig_prefix}{name}.png)"

    def add(self, *lines: str) -> None:
        self.lines.extend(lines)

    def section(self, res: Results, title: str) -> None:
        self.add(f"## {title} (`{res.name}`)", "")
        if res.experiment.description:
            self.add(f"*{_renamed(res.experiment.description)}.* Experiment file: `experiments/{_kind(res.name)}.toml`"
                     f"{' (its `--smoke` version)' if res.name != _kind(res.name) else ''}.", "")
        if len(res.rows) < res.expected:
            self.add(f"**Unfinished:** {len(res.rows)} of {res.expected} flights so far; the figures below are from those.", "")
        if any(r.get("measure", "flight") == "flight" and r["tracker"] not in REFERENCES for r in res.rows):
            self.add(f"Flown with the {_how(res.rows)}.", "")


def _plt():
    from evplanner.experiments import plots  # noqa: F401 (selects the Agg backend)
    import matplotlib.pyplot as plt

    return plt


def _paper_table(rep: Report, res: Results) -> None:
    rep.section(res, "Success rates, the paper's table")
    by = _group(res.rows, "cell", "tracker")
    depths = sorted({float(c.split("/")[0][1:]) for c, _ in by})
    head = ["depth", "drone y 0", "drone y ±1", "drone y ±2"]
    body = []
    for d in depths:
        cells = []
        for row in (0, 1, 2):
            cell = f"d{d:g}/row{row}"
            p = PAPER_SUCCESS.get(cell)
            ours = {t: _rate(by.get((cell, t), [])) for t in (*PERCEIVING, ORACLE)}
            cells.append(f"EV {_f(ours['ev'])} ({_f(p and p[1])}) · Depth {_f(ours['depth'])} ({_f(p and p[0])}) · oracle {_f(ours['oracle'])}")
        body.append([f"{d:g} m", *cells])
    per_cell = sorted({len(v) for v in by.values()})
    n_txt = "/".join(map(str, per_cell))
    distinct = sorted({_distinct(v) for v in by.values()})
    d_txt = str(distinct[0]) if len(distinct) == 1 else f"{distinct[0]}–{distinct[-1]}"
    rep.add(f"Ours, with the paper's value in brackets (the paper: 10 flights a cell); each of ours is {n_txt} flight(s) a tracker, "
            "spread over the cell's sign and gate-direction variants (run r flies variant r mod variants with seed r), "
            f"of which **{d_txt} distinct** per cell and tracker (different flights, not the same flight counted again; "
            "a seed draws the run's variation, `evplanner.scenario.RunVariation`).", "", *_table(head, body))
    per_tracker = _group(res.rows, "tracker")
    rep.add(*_table(["tracker", "flights", "success", "failures"],
                    [[LABEL[t], str(len(per_tracker[t])), _f(_rate(per_tracker[t]), 3), _failures(per_tracker[t])]
                     for t in TRACKERS if t in per_tracker]))
    ev_cells = [(c, _rate(by.get((c, "ev"), [])), PAPER_SUCCESS[c][1]) for c in PAPER_SUCCESS if (c, "ev") in by]
    above = sum(o > p + 1e-9 for _, o, p in ev_cells)
    below = [c for c, o, p in ev_cells if o < p - 1e-9]
    paper_ev = [p for _, _, p in ev_cells]
    rep.headline.append([f"EV success, {len(ev_cells)} cells ({_how(res.rows)})", f"{_mean(paper_ev):.2f} mean ({min(paper_ev, default=math.nan):.1f}–{max(paper_ev, default=math.nan):.1f})",
                         f"{_mean([o for _, o, _ in ev_cells]):.2f} mean; above the paper at {above}, below at {len(below)} of {len(ev_cells)}"])
    if ev_cells:
        rep.discrepancies.append(
            f"**Success rates.** EV is above the paper's figure at {above} of {len(ev_cells)} cells and below at {len(below)}"
            f"{' (' + ', '.join(below) + ')' if below else ''}. Our failures: EV {_failures(per_tracker.get('ev', []))}; Depth "
            f"{_failures(per_tracker.get('depth', []))}. The paper gives no cause for its failures, and its public code has no "
            "crossing or collision check (facts.md), so its rates cannot be traced; ours are the recorded outcome of each flight.")
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(12, 7))
    grids = [("paper Depth", lambda c: PAPER_SUCCESS[c][0]), ("paper EV", lambda c: PAPER_SUCCESS[c][1]), (None, None),
             ("ours Depth", lambda c: _rate(by.get((c, "depth"), []))), ("ours EV", lambda c: _rate(by.get((c, "ev"), []))),
             ("ours oracle", lambda c: _rate(by.get((c, "oracle"), [])))]
    for ax, (title, fn) in zip(axes.flat, grids):
        if title is None:
            ax.axis("off")
            continue
        m = np.array([[fn(f"d{d:g}/row{r}") for r in (0, 1, 2)] for d in (2, 3, 4, 5, 6)])
        ax.imshow(m, vmin=0, vmax=1, cmap="viridis")
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, _f(v), ha="center", va="center", color="w" if v < 0.6 else "k")
        ax.set_xticks(range(3), ["0", "±1", "±2"])
        ax.set_yticks(range(5), ["2", "3", "4", "5", "6"])
        ax.set_xlabel("drone start y (m)")
        ax.set_ylabel("depth (m)")
        ax.set_title(title)
    fig.tight_layout()
    rep.add(rep.figure(fig, "success-heatmaps"), "")


def _energy(rep: Report, res: Results) -> None:
    rep.section(res, "Actuation energy")
    rows = res.rows
    per = _group(rows, "tracker")
    body = []
    for t in TRACKERS:
        rs = [r for r in per.get(t, []) if r["success"]]
        if t in per:
            body.append([LABEL[t], f"{len(per[t])} ({_distinct(per[t])})", f"{_rate(per[t]):.3f}", _ms(_vals(rs, "energy_j")), _ms(_vals(rs, "hover_energy_j")),
                         _ms(_vals(rs, "flight_energy_j")), _ms(_vals(rs, "hover_time_s"), 3)])
    rep.add("Successful flights only (a failed flight's energy stops at the failure).", "",
            *_table(["tracker", "flights (distinct)", "success", "energy (J)", "hover energy (J)", "flight energy (J)", "hover time (s)"], body))
    ref = _reference(rows) or "best"
    rn = SHORT[ref]
    ratio = _pairs(rows, {"tracker": "depth"}, {"tracker": "ev"})
    ev_lim = _pairs(rows, {"tracker": "ev"}, {"tracker": ref})
    dep_lim = _pairs(rows, {"tracker": "depth"}, {"tracker": ref})
    how = _how(rows)
    rep.add(f"Reference: the **{LABEL[ref]}** of each start" + (
        " (optimal control over the whole flight, flown in the same loop: `evplanner eval best`)." if ref == "best" else
        " (legacy rows: a search of the nominal speed of a centre-crossing path, which ordinary flights beat; not a limit)."),
        "")
    best_ok = [r for r in per.get("best", []) if r["success"]]
    if ref == "best" and best_ok:
        rep.add(f"The best known flights: {len(best_ok)} of {len(per['best'])} succeeded; flown {_ms(_vals(best_ok, 'energy_j'))} J against "
                f"the optimal control model's {_ms(_vals(best_ok, 'model_energy_j'))} J; crossing {_ms(_vals(best_ok, 'crossing_offset_m'), 3)} m "
                f"off the ring's centre at t = {_ms(_vals(best_ok, 't_cross_s'), 3)} s.", "")
    rep.add(*_table(["ratio (paired: same start, run and seed; each pair of distinct flights once)", "pairs", "mean", "95 % interval", "min", "max"],
                    [[name, str(len(xs)), _f(_mean(xs), 3), _interval(xs),
                      _f(min(xs) if xs else None, 3), _f(max(xs) if xs else None, 3)]
                     for name, xs in (("Depth / EV", ratio), (f"EV / {rn}", ev_lim), (f"Depth / {rn}", dep_lim))]))
    starts = sorted({r["start"] for r in rows}, key=lambda s: (float(s.split("/")[0][1:]), float(s.split("/y")[1])))
    by = _group(rows, "start", "tracker")
    body = []
    for s in starts:
        e = {t: _vals([r for r in by.get((s, t), []) if r["success"]], "energy_j") for t in TRACKERS}
        srows = [r for r in rows if r["start"] == s]
        body.append([s, *(_ms(e[t], 0) for t in ("ev", "depth", "oracle")), _f(_mean(e[ref]), 0),
                     *(_f(_mean(_pairs(srows, {"tracker": a}, {"tracker": b})), 3) for a, b in (("ev", ref), ("depth", ref), ("ev", "depth")))])
    rep.add("Per start point (`dD/yY`: depth D m, drone y Y m; the ring's start from the paper's table):", "",
            *_table(["start", "EV (J)", "Depth (J)", "oracle (J)", f"{rn} (J)", f"EV / {rn}", f"Depth / {rn}", "EV / Depth"], body))
    rules = how
    rep.headline.append([f"Depth / EV energy, {len(starts)} points ({how})", f"{PAPER_ENERGY_RATIO:g}x", f"{_f(_mean(ratio), 3)}x (95 %: {_interval(ratio)})"])
    rep.headline.append([f"EV / {LABEL[ref]} ({how})", "–",
                         f"{_f(_mean(ev_lim), 3)} ({goal(ev_lim, GOAL_EV_OVER_BEST)}; worst flight {_f(max(ev_lim) if ev_lim else None, 3)})"])
    rep.headline.append([f"Depth / {LABEL[ref]} ({how})", "–", f"{_f(_mean(dep_lim), 3)} (worst flight {_f(max(dep_lim) if dep_lim else None, 3)})"])
    ok = {t: [r for r in per.get(t, []) if r["success"]] for t in PERCEIVING}
    hover = {t: _mean(_vals(ok[t], "hover_time_s")) for t in ok}
    age = {t: _mean(_vals(ok[t], "detection_latency_ms_p50")) for t in ok}
    flight = {t: _mean(_vals(ok[t], "flight_energy_j")) for t in ok}
    if ratio:
        rep.discrepancies.append(
            f"**Energy ratio.** Depth / EV is {_mean(ratio):.3f} here against the paper's {PAPER_ENERGY_RATIO:g}. The paper's Depth-Planner "
            f"perceives about {PAPER_EXTRA_PERCEPTION_S:g} s longer (about 248 J at {PAPER_HOVER_POWER_W:g} W); ours hovers "
            f"{_f(hover['depth'] - hover['ev'], 3)} s longer than EV (EV {_f(hover['ev'], 3)} s, Depth {_f(hover['depth'], 3)} s). "
            f"Both trackers' detections are young (median age EV {_f(age['ev'], 1)} ms, Depth {_f(age['depth'], 1)} ms) and the "
            f"estimator commits under the {rules}, so the hover, the only part of the energy "
            f"perception sets, differs by {_f(hover['depth'] - hover['ev'], 3)} s, while the flight itself costs the same "
            f"(EV {_f(flight['ev'], 1)} J, Depth {_f(flight['depth'], 1)} J). The `latency` section shows what added latency the paper's ratio needs.")
    or_lim = _pairs(rows, {"tracker": "oracle"}, {"tracker": ref})
    if ev_lim and or_lim:
        or_ok = [r for r in per.get("oracle", []) if r["success"]]
        rep.discrepancies.append(
            f"**EV / {rn}.** EV flies at {_mean(ev_lim):.3f}x the {LABEL[ref]} under the {rules} ({goal(ev_lim, GOAL_EV_OVER_BEST)}). "
            f"The oracle planner, which knows the gate's motion, is already at {_mean(or_lim):.3f}x: it hovers "
            f"{_f(_mean(_vals(or_ok, 'hover_time_s')), 3)} s before it plans and flies at the speed the PgNN gives for the depth alone "
            f"({_f(_mean(_vals(or_ok, 'v_pred_m_s')), 2)} m/s on average), while the {LABEL[ref]} starts at t = 0 with the gate's "
            "motion known. EV's own share is its longer hover; the commit-rule section shows how much of it the uncertainty rule takes back.")
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 4.5), gridspec_kw={"width_ratios": [3, 1]})
    x = np.arange(len(starts))
    shown = [t for t in TRACKERS if t in per]
    for i, t in enumerate(shown):
        e = [_vals([r for r in by.get((s, t), []) if r["success"]], "energy_j") for s in starts]
        ax.bar(x + (i - (len(shown) - 1) / 2) * 0.2, [_mean(v) for v in e], 0.2, yerr=[_sd(v) if len(v) > 1 else 0 for v in e],
               label=LABEL[t], color=COLOUR[t], capsize=2)
    ax.set_xticks(x, starts, rotation=60, fontsize=8)
    ax.set_ylabel("energy (J), mean ± sd")
    ax.legend()
    for i, t in enumerate(shown):
        rs = [r for r in per[t] if r["success"]]
        h, f = _mean(_vals(rs, "hover_energy_j")), _mean(_vals(rs, "flight_energy_j"))
        ax2.bar(i, h, color=COLOUR[t], alpha=0.5, label="hover" if i == 0 else None)
        ax2.bar(i, f, bottom=h, color=COLOUR[t], label="flight" if i == 0 else None)
    ax2.set_xticks(range(len(shown)), [LABEL[t] for t in shown])
    ax2.set_ylabel("mean energy (J): hover (light) + flight")
    fig.tight_layout()
    rep.add(rep.figure(fig, "energy-bars"), "")


def _by_tracker_and(rows, setting: str, cells) -> tuple[dict, list, list[list[str]]]:
    """The rows by (tracker, `setting`), the setting's values in the order flown, and a table body
    of one line per tracker (EV first) and value flown: tracker, value, success rate, then
    `cells(tracker, value, rows, successes)`."""
    by = _group(rows, "tracker", setting)
    values = list(dict.fromkeys(r[setting] for r in rows))
    body = []
    for t in PERCEIVING:
        for v in values:
            if rs := by.get((t, v), []):
                body.append([LABEL[t], v, f"{_rate(rs):.3f}", *cells(t, v, rs, [r for r in rs if r["success"]])])
    return by, values, body


def _perceiving_in(rows) -> tuple[str, ...]:
    """The perceiving trackers these rows flew, in table order (an experiment flown before a
    tracker existed, or on some trackers only, has no column or bar for the others)."""
    flown = {r["tracker"] for r in rows}
    return tuple(t for t in PERCEIVING if t in flown)


def _succeeded(by: dict, group: tuple) -> list[dict]:
    return [r for r in by.get(group, []) if r["success"]]


def _ablation(rep: Report, res: Results) -> None:
    rep.section(res, "Ablation: tracker x flight-time model")
    rows = res.rows

    def cells(t, m, rs, ok):
        vs = _pairs(rows, {"tracker": t, "velocity_model": m}, {"tracker": "ev", "velocity_model": "pgnn"})
        return [_ms(_vals(ok, "energy_j")), _ms(_vals(ok, "v_pred_m_s"), 2), f"{_mean([bool(r['t_traj_lengthened']) for r in ok]):.2f}", _f(_mean(vs), 3)]

    by, models, body = _by_tracker_and(rows, "velocity_model", cells)
    rep.add("`speed` is the model's (t_traj = depth / speed); `lengthened` the fraction of flights whose t_traj the planner "
            "lengthened because the sideways path at that speed would saturate the rotors (then the speed model no longer decides).", "",
            *_table(["tracker", "flight time from", "success", "energy (J)", "speed (m/s)", "lengthened", "energy / EV + PgNN (paired)"], body))
    dann = _pairs(rows, {"tracker": "depth", "velocity_model": "ann"}, {"tracker": "ev", "velocity_model": "pgnn"})
    if dann:
        rep.headline.append([f"Depth + ANN / EV + PgNN energy ({_how(rows)})", f"{PAPER_ABLATION_RATIO:g}x", f"{_mean(dann):.3f}x"])
        hov = {t: _mean(_vals(_succeeded(by, (t, "pgnn")), "hover_time_s")) for t in PERCEIVING}
        speed = {m: _mean(_vals(_succeeded(by, ("ev", m)), "v_pred_m_s")) for m in ("pgnn", "ann")}
        rep.discrepancies.append(
            f"**Ablation.** Depth + plain ANN / EV + PgNN is {_mean(dann):.3f} here against the paper's {PAPER_ABLATION_RATIO:g}: "
            f"the trackers' hover times with the PgNN are EV {_f(hov['ev'], 3)} s and Depth {_f(hov['depth'], 3)} s, and the plain ANN, "
            f"trained on the same energy labels, picks {_f(speed['ann'], 2)} m/s on average against the PgNN's {_f(speed['pgnn'], 2)} m/s.")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, t in enumerate(("ev", "depth")):
        e = [_vals(_succeeded(by, (t, m)), "energy_j") for m in models]
        ax.bar(np.arange(len(models)) + (i - 0.5) * 0.38, [_mean(v) for v in e], 0.38, yerr=[_sd(v) if len(v) > 1 else 0 for v in e],
               label=LABEL[t], color=COLOUR[t], capsize=3)
    ax.set_xticks(range(len(models)), models)
    ax.set_ylabel("energy (J), mean ± sd")
    ax.legend()
    fig.tight_layout()
    rep.add(rep.figure(fig, "ablation-bars"), "")


def _tracking(rep: Report, res: Results) -> None:
    rep.section(res, "Tracking: IoU and lateral error vs depth")
    by = _group(res.rows, "depth_m", "tracker")
    depths = sorted({r["depth_m"] for r in res.rows})
    trackers = _perceiving_in(res.rows)
    body = []
    for d in depths:
        row = [f"{d:g} m"]
        for t in trackers:
            rs = by.get((d, t), [])
            row += [_ms(_vals(rs, "mean_iou"), 3), _f(max(_vals(rs, "peak_iou"), default=math.nan), 3),
                    _ms([v * 1e3 for v in _vals(rs, "lateral_error_m")], 1), _f(_mean(_vals(rs, "detection_rate")), 2)]
        body.append(row)
    rep.add("A 1.5 s hover in front of the moving ring, each tracker scored on every time step with the ring fully in view "
            "(a missed detection scores IoU 0): mean over runs ± sd.", "",
            *_table(["depth", *(f"{LABEL[t]} {c}" for t in trackers for c in ("mean IoU", "peak IoU", "lateral error (mm)", "detection rate"))], body))
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for t in trackers:
        m = [_vals(by.get((d, t), []), "mean_iou") for d in depths]
        a1.errorbar(depths, [_mean(v) for v in m], [_sd(v) if len(v) > 1 else 0 for v in m], label=f"{LABEL[t]} mean", color=COLOUR[t], capsize=3)
        a1.plot(depths, [max(_vals(by.get((d, t), []), "peak_iou"), default=math.nan) for d in depths], "--", color=COLOUR[t], label=f"{LABEL[t]} peak")
        e = [[v * 1e3 for v in _vals(by.get((d, t), []), "lateral_error_m")] for d in depths]
        a2.errorbar(depths, [_mean(v) for v in e], [_sd(v) if len(v) > 1 else 0 for v in e], label=LABEL[t], color=COLOUR[t], capsize=3)
    a1.set_xlabel("depth (m)")
    a1.set_ylabel("IoU with the ground-truth box")
    a1.legend()
    a2.set_xlabel("depth (m)")
    a2.set_ylabel("lateral error (mm)")
    a2.legend()
    fig.tight_layout()
    rep.add(rep.figure(fig, "tracking-iou"), "")


def _commit_rule(rep: Report, res: Results) -> None:
    rep.section(res, "When to commit: a fixed span or the estimate's uncertainty")
    rows = res.rows

    def cells(t, c, rs, ok):
        return [_ms(_vals(ok, "hover_time_s"), 3), _ms(_vals(ok, "perception_time_s"), 3), _ms(_vals(ok, "detections_used"), 0),
                _ms(_vals(ok, "energy_j")), _failures(rs)]

    by, rules, body = _by_tracker_and(rows, "commit_rule", cells)
    rep.add(*_table(["tracker", "rule", "success", "hover (s)", "perception (s)", "detections used", "energy (J)", "failures"], body))
    for t in PERCEIVING:
        saved = [1 - x for x in _pairs(rows, {"tracker": t, "commit_rule": "uncertainty"}, {"tracker": t, "commit_rule": "span"})]
        if saved:
            word = "less" if _mean(saved) >= 0 else "more"
            rep.add(f"- {LABEL[t]}: the uncertainty rule uses {_f(100 * abs(_mean(saved)), 2)} % {word} energy than the span rule "
                    f"(paired saving, 95 %: {_interval(saved, 2, 100.0)} %).")
    energy = next((r for n, r in rep.results.items() if _kind(n) == "energy"), None)
    if energy is not None:
        ref = _reference(energy.rows) or "best"
        limit = {(r["start"], r["run"]): r for r in energy.rows if r["tracker"] == ref and r["success"]}
        for t in PERCEIVING:
            for c in rules:
                flown = [r for r in by.get((t, c), []) if r["success"] and (r["start"], r["run"]) in limit]
                xs = [r["energy_j"] / limit[(r["start"], r["run"])]["energy_j"] for r in flown]
                if xs:
                    how = _how(flown)
                    rep.add(f"- {LABEL[t]} / {SHORT[ref]}, {how}: {_mean(xs):.3f} (95 %: {_interval(xs)}; worst {max(xs):.3f}; "
                            f"{goal(xs, GOAL_EV_OVER_BEST)}; {len(xs)} flights paired with `{energy.name}`'s {LABEL[ref]} of the same start and run)")
                    rep.headline.append([f"{LABEL[t]} / {LABEL[ref]} ({how}, `{res.name}`)", "–",
                                         f"{_mean(xs):.3f} ({goal(xs, GOAL_EV_OVER_BEST) + '; ' if t == 'ev' else ''}worst flight {max(xs):.3f})"])
    rep.add("")
    hov = {(t, c): _mean(_vals(_succeeded(by, (t, c)), "hover_time_s")) for t in PERCEIVING for c in rules}
    rep.headline.append(["hover time, span rule: EV / Depth", "–", f"{_f(hov.get(('ev', 'span')), 3)} s / {_f(hov.get(('depth', 'span')), 3)} s"])
    rep.headline.append(["hover time, uncertainty rule: EV / Depth", "–",
                         f"{_f(hov.get(('ev', 'uncertainty')), 3)} s / {_f(hov.get(('depth', 'uncertainty')), 3)} s"])
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    trackers = _perceiving_in(rows)
    for i, c in enumerate(rules):
        for ax, key in ((a1, "hover_time_s"), (a2, "energy_j")):
            v = [_vals(_succeeded(by, (t, c)), key) for t in trackers]
            ax.bar(np.arange(len(trackers)) + (i - (len(rules) - 1) / 2) * 0.38, [_mean(x) for x in v], 0.38, yerr=[_sd(x) if len(x) > 1 else 0 for x in v],
                   label=c, capsize=3, color=("tab:purple", "tab:cyan")[i % 2])
    for ax, lab in ((a1, "hover time (s)"), (a2, "energy (J)")):
        ax.set_xticks(range(len(trackers)), [LABEL[t] for t in trackers])
        ax.set_ylabel(lab + ", mean ± sd")
        ax.legend(title="commit rule")
    fig.tight_layout()
    rep.add(rep.figure(fig, "commit-rule"), "")


def _crossing(xs: list[float], ys: list[float], level: float) -> float | None:
    for (x0, y0), (x1, y1) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
        if y0 < level <= y1:
            return x0 + (level - y0) * (x1 - x0) / (y1 - y0)
    return None


def _latency(rep: Report, res: Results) -> None:
    rep.section(res, "Energy vs added latency")
    rows = res.rows
    dep = [r for r in rows if r["part"] == "depth"]
    ev = [r for r in rows if r["part"] == "ev"]
    ev0 = {(r["start"], r["run"]): r for r in ev if r["ev_extra_latency_ms"] == 0 and r["success"]}
    dep0 = {(r["start"], r["run"]): r for r in dep if r["depth_extra_latency_ms"] == 0 and r["success"]}

    def ratio(rs, base):
        return [r["energy_j"] / base[(r["start"], r["run"])]["energy_j"] for r in rs if r["success"] and (r["start"], r["run"]) in base]

    body, xs, ys = [], [], []
    for lat, rs in sorted(_group(dep, "depth_extra_latency_ms").items()):
        ok = [r for r in rs if r["success"]]
        q = ratio(rs, ev0)
        body.append([f"Depth +{lat:g} ms", f"{_rate(rs):.2f}", _ms(_vals(ok, "hover_time_s"), 3), _ms(_vals(ok, "energy_j")), _f(_mean(q), 3)])
        xs.append(lat / 1e3)
        ys.append(_mean(q))
    for lat, rs in sorted(_group(ev, "ev_extra_latency_ms").items()):
        ok = [r for r in rs if r["success"]]
        body.append([f"EV +{lat:g} ms", f"{_rate(rs):.2f}", _ms(_vals(ok, "hover_time_s"), 3), _ms(_vals(ok, "energy_j")),
                     _f(_mean([dep0[(r["start"], r["run"])]["energy_j"] / r["energy_j"] for r in ok if (r["start"], r["run"]) in dep0]), 3)])
    rep.add("Depth / EV: each flight's energy over the flight of the same start and run by the other tracker with no added latency.", "",
            *_table(["pipeline", "success", "hover (s)", "energy (J)", "Depth / EV"], body))
    at = _crossing(xs, ys, PAPER_ENERGY_RATIO)
    finite = [(x, y) for x, y in zip(xs, ys) if math.isfinite(y)]
    if at is not None:
        where = f"{at:.2f} s of added depth latency"
    elif len(finite) >= 2:
        slope, icept = _line([x for x, _ in finite], [y for _, y in finite])
        cross = (PAPER_ENERGY_RATIO - icept) / slope if slope > 0 else math.nan
        where = (f"not reached by {max(xs):g} s (Depth / EV {finite[-1][1]:.3f}); extrapolated, at {cross:.2f} s" if cross > max(xs)
                 else f"already at {min(xs):g} s" if finite[0][1] >= PAPER_ENERGY_RATIO else "never")
    else:
        where = "–"
    rep.add(f"The paper's {PAPER_ENERGY_RATIO:g}x Depth / EV appears at: **{where}**.", "")
    ev_base = _mean([r["energy_j"] for r in ev0.values()])
    hover_w = [r["hover_energy_j"] / r["hover_time_s"] for r in dep if r["success"] and r["hover_time_s"]]
    r0 = ys[0] if ys and xs[0] == 0 else math.nan
    if math.isfinite(ev_base) and hover_w and math.isfinite(r0):
        implied = PAPER_HOVER_POWER_W * PAPER_EXTRA_PERCEPTION_S / (PAPER_ENERGY_RATIO - 1)
        rep.discrepancies.append(
            f"**The latency the paper's ratio needs.** {PAPER_ENERGY_RATIO:g}x with {PAPER_EXTRA_PERCEPTION_S:g} s more perceiving "
            f"at {PAPER_HOVER_POWER_W:g} W implies an EV flight of about {implied:.0f} J in the paper; ours cost {ev_base:.0f} J (the "
            f"deceleration and the stop past the gate included, which the paper's public code did not count). At our hover power "
            f"({_mean(hover_w):.1f} W) and the ratio with no added latency ({r0:.3f}), the same ratio needs about "
            f"{(PAPER_ENERGY_RATIO - r0) * ev_base / _mean(hover_w):.1f} s more hover; the latency sweep finds it at {where}.")
    rep.headline.append([f"added depth latency for Depth / EV = {PAPER_ENERGY_RATIO:g}x ({_how(rows)})", f"~{PAPER_EXTRA_PERCEPTION_S:g} s (its Depth perceives 2 s longer)", where])
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.plot(xs, ys, "o-", color=COLOUR["depth"])
    a1.axhline(PAPER_ENERGY_RATIO, color="k", ls="--", label=f"paper {PAPER_ENERGY_RATIO:g}x")
    a1.set_xlabel("added depth-pipeline latency (s)")
    a1.set_ylabel("energy Depth / EV")
    a1.legend()
    g = sorted(_group(ev, "ev_extra_latency_ms").items())
    a2.plot([k for k, _ in g], [_mean(_vals([r for r in v if r["success"]], "energy_j")) for _, v in g], "o-", color=COLOUR["ev"])
    a2.set_xlabel("added EV-pipeline latency (ms)")
    a2.set_ylabel("EV energy (J)")
    fig.tight_layout()
    rep.add(rep.figure(fig, "latency-ratio"), "")


STRESS_NOTES = {
    "dim": "The event camera sees log intensity, so a dimmer scene scales every pixel alike and leaves its contrast, and so "
           "its events, nearly as they were; our emulator's noise does not grow in the dark (real sensors' and v2e's does), so "
           "this part shows the sensor model's limit, not a real camera's. The depth camera does not see intensity at all.",
}
"""What a stress part can and cannot show, stated beside its table."""

STRESS_AXES = {"gate-speed": "gate_speed_m_s", "far": "depth_m", "event-noise": "event_noise_scale", "depth-noise": "depth_noise_scale",
               "contrast": "contrast_threshold", "dim": "exposure_gain"}


def _stress(rep: Report, res: Results) -> None:
    rep.section(res, "Stress: where each planner starts to fail")
    parts = list(dict.fromkeys(r["part"] for r in res.rows))
    plt = _plt()
    fig, axes = plt.subplots(1, max(len(parts), 1), figsize=(3.2 * max(len(parts), 1), 3.4), squeeze=False)
    for ax, part in zip(axes[0], parts):
        rows = [r for r in res.rows if r["part"] == part]
        key = STRESS_AXES.get(part, "depth_m")
        body = []
        for t in TRACKERS:
            for v, rs in sorted(_group([r for r in rows if r["tracker"] == t], key).items()):
                ok = [r for r in rs if r["success"]]
                off = _vals(ok, "crossing_offset_m")
                body.append([LABEL[t], f"{v:g}", str(len(rs)), f"{_rate(rs):.2f}", _ms(_vals(ok, "hover_time_s"), 3), _ms(_vals(ok, "energy_j")),
                             _f(max(off) if off else None, 3), _failures(rs)])
            g = sorted(_group([r for r in rows if r["tracker"] == t], key).items())
            if g:
                ax.plot([k for k, _ in g], [_rate(v) for _, v in g], "o-", label=LABEL[t], color=COLOUR[t])
        rep.add(f"### {part} (`{key}`)", "", *([STRESS_NOTES[part], ""] if part in STRESS_NOTES else []), *_table(["tracker", key, "flights", "success", "hover (s)", "energy (J)", "worst crossing offset (m)", "failures"], body))
        ax.set_title(part)
        ax.set_xlabel(key)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("success rate")
        ax.legend(fontsize=7)
    fig.tight_layout()
    rep.add(rep.figure(fig, "stress-success"), "")


def _wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval (95 %) of a success rate k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(centre - half, 0.0), min(centre + half, 1.0))


def _successes(rows) -> tuple[int, int]:
    return sum(bool(r["success"]) for r in rows), len(rows)


def _rate_cell(rows) -> str:
    k, n = _successes(rows)
    if not n:
        return "–"
    lo, hi = _wilson(k, n)
    return f"{k}/{n} = {k / n:.2f} ({lo:.2f} – {hi:.2f})"


MANEUVER_ARMS = (("ev", "whole-flight"), ("depth", "whole-flight"), ("ev", "hover-only"))


def _arm_label(t: str, span: str) -> str:
    return f"{LABEL[t]}, whole flight" if span == "whole-flight" else "open loop (hover-only EV)"


def _maneuver(rep: Report, res: Results) -> None:
    """Success against the time from the maneuver to the crossing per arm, beside the analytic
    bound at each tracker's reaction time; the paper's table flown both ways."""
    from evplanner.planner.params import PlannerParams, ReplanParams
    from evplanner.planner.estimate import EstimatorParams
    from evplanner.planner.reaction import lateral_accel_limit_m_s2, reaction_time_s, ring_clearance_m
    from evplanner.vehicle.params import BEBOP2
    from evplanner.world.gate import GateParams

    rep.section(res, "Gates that change course: perception through the whole flight")
    rows = res.rows
    man = [r for r in rows if r["part"] != "table" and r["maneuver_lead_s"] > 0]
    arm = {a: [r for r in man if (r["tracker"], r["perception"]) == a] for a in MANEUVER_ARMS}
    accel, clearance = lateral_accel_limit_m_s2(BEBOP2, PlannerParams().max_thrust_fraction), ring_clearance_m(GateParams(), BEBOP2)
    tau = {}
    for t in ("ev", "depth"):
        rs = [r for r in arm[(t, "whole-flight")] if r["detection_latency_ms_p50"] is not None and r["perception_time_s"]]
        if rs:
            age = float(np.median([r["detection_latency_ms_p50"] for r in rs])) * 1e-3
            rate = float(np.median([r["detections_used"] / r["perception_time_s"] for r in rs]))
            tau[t] = (reaction_time_s(age, rate, ReplanParams().window_points, EstimatorParams().window_s), age, rate)
    if man:
        rep.add(f"Each maneuver changes the ring's velocity by dv ({', '.join(f'{v:g}' for v in sorted({r['maneuver_dv_m_s'] for r in man}))} m/s) "
                "the given time before the crossing of its start's hover-only oracle flight (the flown crossing may differ a little). Success rates with their 95 % (Wilson) intervals; `bound` is the share of those flights "
                f"that the analytic bound (`planner/reaction.py`: lateral acceleration {accel:.1f} m/s², clearance {clearance:.3f} m) "
                "lets a planner with the tracker's reaction time absorb.", "")
        for t, (tt, age, rate) in tau.items():
            rep.add(f"- {LABEL[t]}'s reaction time: {tt * 1e3:.0f} ms, its detections' median age ({age * 1e3:.1f} ms) plus half its "
                    f"in-flight estimator window ({ReplanParams().window_points} readings at its measured {rate:.0f} Hz, at most "
                    f"{EstimatorParams().window_s:g} s).")
        rep.add("")
        leads = sorted({r["maneuver_lead_s"] for r in man})
        body = []
        for lead in leads:
            at = {a: [r for r in rs if r["maneuver_lead_s"] == lead] for a, rs in arm.items()}
            diff = _success_pairs(at[("ev", "whole-flight")], at[("depth", "whole-flight")])
            allow = [f"{_share_allowed(at[(t, 'whole-flight')], tau[t][0], accel, clearance):.2f}" if t in tau else "–" for t in ("ev", "depth")]
            body.append([f"{lead:g} s", *(_rate_cell(at[a]) for a in MANEUVER_ARMS),
                         f"{_mean(diff):+.2f} ({_interval(diff, 2)})" if diff else "–", *allow])
        rep.add(*_table(["maneuver before crossing", *(_arm_label(*a) for a in MANEUVER_ARMS), "EV − Depth, paired (95 %)", "bound: EV", "bound: Depth"], body))
        if "ev" in tau:
            allowed = [r for r in arm[("ev", "whole-flight")] if absorbed(r["maneuver_lead_s"], tau["ev"][0], r["maneuver_dv_m_s"], accel, clearance)]
            if allowed:
                k = _successes(allowed)[0]
                rep.add(f"- EV succeeds in {k} of the {len(allowed)} flights that the bound says its reaction time allows "
                        f"({k / len(allowed):.2f}; goal ≥ 0.90 {'met' if k / len(allowed) >= 0.9 else 'not met'}).")
        rep.add("")
        plt = _plt()
        fig, ax = plt.subplots(figsize=(7, 4))
        for i, a in enumerate(MANEUVER_ARMS):
            pts = [(lead, [r for r in arm[a] if r["maneuver_lead_s"] == lead]) for lead in leads]
            pts = [(x, rs) for x, rs in pts if rs]
            if not pts:
                continue
            xs = np.array([x for x, _ in pts]) + (i - 1) * 0.01
            ys = np.array([_rate(rs) for _, rs in pts])
            ci = np.array([_wilson(*_successes(rs)) for _, rs in pts])
            ax.errorbar(xs, ys, yerr=[ys - ci[:, 0], ci[:, 1] - ys], marker="o", capsize=3, label=_arm_label(*a),
                        color=COLOUR.get(a[0]) if a[1] == "whole-flight" else "tab:grey")
        for t in tau:
            ys = [_share_allowed([r for r in arm[(t, "whole-flight")] if r["maneuver_lead_s"] == lead], tau[t][0], accel, clearance) for lead in leads]
            ax.plot(leads, ys, "--", color=COLOUR.get(t), alpha=0.7, label=f"bound at {LABEL[t]}'s {tau[t][0] * 1e3:.0f} ms")
        ax.set_xlabel("maneuver before the crossing (s)")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.03, 1.03)
        ax.legend(fontsize=8)
        fig.tight_layout()
        rep.add(rep.figure(fig, "maneuver-success"), "")
    table = [r for r in rows if r["part"] == "table"]
    if table:
        rep.add("The paper's 15 cells with no maneuver, each tracker perceiving in the hover only (the paper's) and through the whole flight:", "")
        body = []
        for t in ("ev", "depth"):
            for span in ("hover-only", "whole-flight"):
                rs = [r for r in table if r["tracker"] == t and r["perception"] == span]
                if rs:
                    ok = [r for r in rs if r["success"]]
                    body.append([LABEL[t], span, _rate_cell(rs), _ms(_vals(ok, "energy_j")), _ms(_vals(rs, "replans"))])
            ratio = _pairs(table, {"tracker": t, "perception": "whole-flight"}, {"tracker": t, "perception": "hover-only"})
            if ratio:
                rep.add(f"- {LABEL[t]}: whole-flight / hover-only energy, paired: {_mean(ratio):.4f} (95 %: {_interval(ratio, 4)}; {len(ratio)} pairs)")
        rep.add("", *_table(["tracker", "perception", "success (95 %)", "energy (J)", "replans"], body))


def _success_pairs(a_rows, b_rows) -> list[float]:
    """Success(a) - success(b) of flights of the same start, dv and run."""
    key = lambda r: (r["start"], r["maneuver_dv_m_s"], r["run"])  # noqa: E731
    b = {key(r): r for r in b_rows}
    return [float(bool(r["success"])) - float(bool(b[key(r)]["success"])) for r in a_rows if key(r) in b]


def _share_allowed(rows, reaction_s: float, accel: float, clearance: float) -> float:
    return sum(absorbed(r["maneuver_lead_s"], reaction_s, r["maneuver_dv_m_s"], accel, clearance) for r in rows) / len(rows) if rows else math.nan


def _generic(rep: Report, res: Results) -> None:
    rep.section(res, res.name)
    body = []
    for (part, t), rs in _group(res.rows, "part", "tracker").items():
        body.append([part or "–", LABEL.get(t, t), str(len(rs)), f"{_rate(rs):.3f}", _ms(_vals([r for r in rs if r["success"]], "energy_j"))])
    rep.add(*_table(["part", "tracker", "flights", "success", "energy (J)"], body))


SECTIONS = {"paper-table": _paper_table, "energy": _energy, "ablation": _ablation, "tracking": _tracking, "commit-rule": _commit_rule,
            "latency": _latency, "stress": _stress, "maneuver": _maneuver}


def _runs_table(results: dict[str, Results]) -> list[str]:
    body = []
    for name, res in results.items():
        e = res.experiment
        wall = sum(float(s.get("wall_time_s", 0.0)) for s in res.sweeps)
        distinct = len({r["id"] for r in res.rows})
        commits = ", ".join(dict.fromkeys(str(s["commit"]) for s in res.sweeps if s.get("commit"))) or "–"
        runs = sorted({p.runs or e.runs for p in e.parts})
        body.append([f"`{name}`", f"{len(res.rows)} / {res.expected}", str(distinct), f"{wall / 60:.1f} min" if res.sweeps else "–",
                     str(len(res.sweeps)), f"{e.seed0}..{e.seed0 + max(runs) - 1}", commits])
    return _table(["experiment", "flights done / declared", "distinct flights", "sweep wall time", "sweeps", "seeds", "code commit"], body)


def _kind(name: str) -> str:
    """The experiment a result folder is a version of (`energy-smoke` is `energy`'s smoke version)."""
    return name.removesuffix("-smoke")


def default_output(root: str | Path) -> Path:
    """Where `evplanner report RESULTS` writes without -o: docs/<RESULTS folder's name>.md, so the
    full results/ give docs/results.md and results-smoke/ gives docs/results-smoke.md, never it."""
    return Path("docs") / f"{Path(root).resolve().name}.md"


def _provenance(names: list[str]) -> str:
    """The report's first sentence: what it was written from. A report of smoke sweeps says so and
    does not claim to be docs/results.md, whatever file it went to."""
    if names and all(n != _kind(n) for n in names):
        return ("Written by `evplanner report` from smoke sweeps alone (`evplanner sweep --smoke`: a few flights per experiment, "
                "in `<experiment>-smoke/`), not the full results: this is not docs/results.md.")
    return ("Written by `evplanner report results/ -o docs/results.md --force` from the committed results alone "
            "(`results/<experiment>/`: the experiment as flown, one JSON line per flight, and each sweep's wall time); "
            "regenerate it rather than edit it.")


def write_report(root: str | Path, out: str | Path) -> dict:
    """`out` (Markdown) and its figures in `<out's stem>/` beside it, from the results under `root`."""
    results = load_results(root)
    out = Path(out)
    fig_dir = out.parent / out.stem
    for written in (out, fig_dir):
        if written.resolve().is_relative_to(Path(root).resolve()):
            raise ConfigError(f"{written} is inside the results {root}: the report never writes into its input")
    rep = Report(results, fig_dir, f"{out.stem}/")
    machines = sorted({describe(s["machine"]) if isinstance(s["machine"], dict) else str(s["machine"])
                       for r in results.values() for s in r.sweeps if s.get("machine")})
    rank = {n: i for i, n in enumerate(ORDER)}
    ordered = sorted(results, key=lambda n: (rank.get(_kind(n), len(ORDER)), n))
    for name in ordered:
        SECTIONS.get(_kind(name), _generic)(rep, results[name])
    head = [
        "# Results: EV-Planner re-implemented, beside the paper",
        "",
        _provenance(ordered) + " Every flight is lockstep and seeded: `evplanner sweep experiments/<name>.toml` "
        "flies the same flights again." + (f" Machine: {', '.join(machines)}." if machines else ""),
        "",
        "## Headline",
        "",
        *_table(["", "paper", "ours"], rep.headline),
        "## Runs",
        "",
        *_runs_table({n: results[n] for n in ordered}),
    ]
    tail = ["## Where we differ from the paper, and why", "", *(f"- {d}" for d in rep.discrepancies), ""] if rep.discrepancies else []
    text = "\n".join([*head, *rep.lines, *tail]).rstrip() + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(out) as tmp:
        Path(tmp).write_text(text)
    return {"report": str(out), "figures": [str(p) for p in rep.figures], "experiments": ordered,
            "flights": sum(len(r.rows) for r in results.values())}


def headline_table(markdown: str) -> str:
    """The headline table of a report (what the README shows)."""
    lines = markdown.splitlines()
    i = lines.index("## Headline") + 2
    j = i
    while j < len(lines) and lines[j].startswith("|"):
        j += 1
    return "\n".join(lines[i:j]) + "\n"


README_MARK = "<!-- headline: the table below is the report's (a test checks) -->\n"


def update_readme(readme: str | Path, markdown: str) -> None:
    """Put the report's headline table under the README's headline mark (`report --readme`)."""
    path = Path(readme)
    text = path.read_text()
    if README_MARK not in text:
        raise ConfigError(f"{path}: no headline mark ({README_MARK.strip()}) to put the table under")
    start = text.index(README_MARK) + len(README_MARK)
    end = start
    lines = text[start:].splitlines(keepends=True)
    for line in lines:
        if not line.startswith("|"):
            break
        end += len(line)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text[:start] + headline_table(markdown) + text[end:])
