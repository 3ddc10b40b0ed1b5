"""The numbers of docs/results.md and reports/run-results/README.md that the
committed runs decide, recomputed from them: the bootstrap intervals quoted
for headline differences, the seeds behind the reward_offset_ant reading,
the host speeds, the equal-wall-time order of DCRL-ME and bd-pga-dc, the
thesis's good-solution counts and the operators' success rates.

Runs come from ``reports/run-results``. Of the five reports made before it
existed (2026-12-13 and 14, runs not kept), contrastive_only's three are made
again from runs there; what the page still quotes of the old ones (the
withdrawn greedy_actors and greedy_slots point-omni reports, for the record,
and the history of the fair-ablation changes) is read from their own tidy
``metrics.csv`` and checked against their ``uncertainty.md``.
"""

from __future__ import annotations

import csv
import json
import re
from collections import defaultdict
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from bdlab.ablation.stats import bootstrap, median_ratio

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "reports" / "run-results"
REPORTS = ROOT / "reports"
RESULTS = (ROOT / "docs" / "results.md").read_text()
RUNS_README = (RUNS / "README.md").read_text()


def _text(page: str) -> str:
    """The page with its line breaks and indentation folded into spaces."""
    return re.sub(r"\s*\n\s*", " ", page)


TEXT = _text(RESULTS)


def _n(x: float) -> str:
    """A number as the page writes it: 22 062."""
    return f"{round(x):,}".replace(",", " ")


@cache
def _rows(folder: Path) -> tuple[dict, ...]:
    with open(folder / "metrics.csv", newline="") as f:
        return tuple({k: float(v) for k, v in r.items()} for r in csv.DictReader(f))


def _seeds(ablation: str, task: str, budget: str, arm: str) -> dict[int, Path]:
    folder = RUNS / ablation / task / budget / arm
    return {int(p.name[1:]): p for p in sorted(folder.glob("s*")) if p.is_dir()}


@cache
def _report_finals(report: str, metric: str = "qd_score") -> dict:
    """(task, arm) -> {seed: final ``metric``} from a report's tidy table."""
    last = {}
    with open(REPORTS / report / "metrics.csv", newline="") as f:
        for r in csv.DictReader(f):
            key = (r["task"], r["arm"], int(r["seed"]))
            if key not in last or float(r["evaluations"]) >= float(
                last[key]["evaluations"]
            ):
                last[key] = r
    finals = defaultdict(dict)
    for (task, arm, seed), r in last.items():
        finals[(task, arm)][seed] = float(r[metric])
    return finals


def _finals(source, arm: str, metric: str = "qd_score") -> dict[int, float]:
    """{seed: final value}; ``source`` is (ablation, task, budget) in
    reports/run-results or (report folder, task)."""
    if len(source) == 3:
        return {s: _rows(p)[-1][metric] for s, p in _seeds(*source, arm).items()}
    return _report_finals(source[0], metric)[(source[1], arm)]


def ratio_interval(x, y, resamples: int = 10_000, seed: int = 0):
    """The ratio of medians median(x) / median(y) and the reports' 95 %
    percentile bootstrap interval of it, seeds resampled with their pairs kept
    (:func:`bdlab.ablation.stats.bootstrap`, the one the reports quote).

    Args:
        x: ``(n,)`` final values of one arm, ordered by seed.
        y: ``(n,)`` the other arm's, the same seeds in the same order.
        resamples: bootstrap resamples.
        seed: the resampling generator's seed.

    Returns:
        (ratio, low, high).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    low, high = bootstrap(median_ratio, (x, y), True, resamples, seed)
    return float(np.median(x) / np.median(y)), float(low), float(high)


def _quote(ratio: float, low: float, high: float, n: int) -> str:
    def bound(v):  # a bound that would print as 1.00 keeps its third digit
        return f"{v:.3f}" if f"{v:.2f}" == "1.00" else f"{v:.2f}"

    return f"ratio {ratio:.2f}, 95 % bootstrap interval {bound(low)}-{bound(high)}, {n} seeds"


def test_the_interval_is_a_paired_percentile_bootstrap():
    """By hand: three seeds, each resample's ratio of medians."""
    x, y = [2.0, 4.0, 6.0], [1.0, 2.0, 3.0]
    assert ratio_interval(x, y) == (2.0, 2.0, 2.0)  # pairs kept: always 2
    ratio, low, high = ratio_interval([1.0, 2.0, 9.0], [1.0, 1.0, 1.0], resamples=2000)
    assert ratio == 2.0 and low == 1.0 and high == 9.0


# contrastive_only's superseded Xeon ant-omni demo report, whose account the
# page keeps for the record: read from its tidy metrics.csv (runs not kept).
CO_ANT_DEMO_OLD = ("contrastive_only/2026-12-13_ea38d10_ant-omni_demo", "ant-omni")
CO_ANT_DEMO = ("contrastive_only", "ant-omni", "demo")
CO_PT_SMALL = ("contrastive_only", "point-omni", "small")
CO_PT_DEMO = ("contrastive_only", "point-omni", "demo")
CO_ANT_SMALL = ("contrastive_only", "ant-omni", "small")
WALKER = ("tasks", "walker", "small")
TASKS_ANT = ("tasks", "ant-omni", "small")
BD_INPUT = ("bd_input", "ant-omni", "demo")
GA_ANT = ("greedy_actors", "ant-omni", "demo")
OFFSET = ("reward_offset", "point-omni", "small")
OFFSET_ANT = ("reward_offset_ant", "ant-omni", "demo")
OFFSET_ANT_SMALL = ("reward_offset_ant", "ant-omni", "small")
EXPLORE = ("explore", "point-omni", "small")
LENGTH = ("length_scale", "point-omni", "small")
SUCC_ANT = ("successors", "ant-omni", "demo")
SUCC_PT = ("successors", "point-omni", "small")

QUOTED = [
    (CO_ANT_DEMO_OLD, "bd-pga-1", "pga-me"),
    (CO_ANT_DEMO_OLD, "pga-me", "me"),
    (CO_ANT_DEMO, "bd-pga-1", "pga-me"),
    (CO_ANT_DEMO, "pga-me", "me"),
    (CO_PT_SMALL, "bd-pga-1", "pga-me"),
    (CO_PT_SMALL, "bd-pga-1", "me"),
    (CO_PT_SMALL, "pga-me", "me"),
    (CO_PT_DEMO, "bd-pga-1", "pga-me"),
    (CO_PT_DEMO, "me", "pga-me"),
    (CO_ANT_SMALL, "bd-pga-1", "pga-me"),
    (CO_ANT_SMALL, "pga-me", "me"),
    (WALKER, "pga-me", "me"),
    (WALKER, "bd-pga-4", "pga-me"),
    (WALKER, "bd-pga-1", "pga-me"),
    (WALKER, "bd-pga-4", "bd-pga-1"),
    (TASKS_ANT, "bd-pga-4", "pga-me"),
    (BD_INPUT, "bd-input-1", "pga-me"),
    (BD_INPUT, "bd-pga-1", "pga-me"),
    (GA_ANT, "bd-pga-8", "pga-me"),
    (GA_ANT, "bd-pga-16", "pga-me"),
    (OFFSET, "pga-me-offset3", "pga-me"),
    (OFFSET, "bd-pga-1-offset3", "bd-pga-1"),
    (OFFSET, "bd-pga-1", "pga-me"),
    (OFFSET, "bd-pga-1-offset3", "pga-me"),
    (OFFSET, "bd-pga-1-offset3", "pga-me-offset3"),
    (OFFSET_ANT, "pga-me", "pga-me-raw"),
    (OFFSET_ANT, "bd-pga-1", "bd-pga-1-raw"),
    (OFFSET_ANT, "bd-pga-1-raw", "pga-me-raw"),
    (OFFSET_ANT, "bd-pga-1", "pga-me"),
    (OFFSET_ANT, "bd-pga-1", "pga-me-raw"),
    (OFFSET_ANT, "pga-me-raw", "pga-me"),
    (OFFSET_ANT_SMALL, "pga-me-raw", "pga-me"),
    (OFFSET_ANT_SMALL, "bd-pga-1", "bd-pga-1-raw"),
    (OFFSET_ANT_SMALL, "bd-pga-1", "pga-me"),
    (OFFSET_ANT_SMALL, "bd-pga-1", "pga-me-raw"),
    (OFFSET_ANT_SMALL, "bd-pga-1-raw", "pga-me-raw"),
    (EXPLORE, "explore-0.5", "pga-me"),
    (EXPLORE, "explore-0.5", "bd-pga-1"),
    (SUCC_ANT, "dcg-me", "pga-me"),
    (SUCC_ANT, "dcrl-me", "pga-me"),
    (SUCC_ANT, "dcrl-me", "dcg-me"),
    (SUCC_PT, "dcg-me", "pga-me"),
    (SUCC_PT, "dcrl-me", "pga-me"),
    (SUCC_PT, "dcrl-me", "dcg-me"),
    (SUCC_PT, "bd-pga-dc", "pga-me"),
    (SUCC_PT, "bd-pga-dc", "bd-pga-1"),
    (SUCC_PT, "bd-pga-dc-intended", "bd-pga-dc"),
    (SUCC_PT, "dcg-me", "bd-pga-dc-intended"),
    (SUCC_PT, "bd-pga-dc", "dcrl-me"),
    (TASKS_ANT, "bd-pga-1", "pga-me"),
    (GA_ANT, "bd-pga-1", "pga-me"),
    (GA_ANT, "bd-pga-3", "pga-me"),
    (GA_ANT, "bd-pga-4", "pga-me"),
    (BD_INPUT, "bd-input-1", "bd-pga-1"),
    (LENGTH, "l-0.3", "pga-me"),
    (LENGTH, "l-0.05", "l-0.1"),
]


def _interval(x: dict[int, float], y: dict[int, float]) -> str:
    """The page's quote of median(x) / median(y) over the seeds both share."""
    assert sorted(x) == sorted(y), "the arms share their seeds, so pairs are kept"
    seeds = sorted(x)
    ratio = ratio_interval([x[s] for s in seeds], [y[s] for s in seeds])
    return _quote(*ratio, len(seeds))


@pytest.mark.parametrize(
    ("source", "arm", "against"),
    QUOTED,
    ids=[f"{s[0]}-{s[1]}-{a}-{b}" for s, a, b in QUOTED],
)
def test_a_quoted_interval_is_the_runs(source, arm, against):
    assert _interval(_finals(source, arm), _finals(source, against)) in TEXT


def _corrected(arm: str) -> dict[int, float]:
    """The walker archives' QD-score rebuilt from each elite's mean over its
    10 re-evaluations (reevaluation.json)."""
    return {
        s: json.loads((p / "reevaluation.json").read_text())["qd_score_corrected"]
        for s, p in _seeds(*WALKER, arm).items()
    }


REEVALUATED = ["bd-pga-1", "bd-pga-4"]


@pytest.mark.parametrize("arm", REEVALUATED)
def test_a_quoted_interval_of_the_corrected_walker_score(arm):
    assert _interval(_corrected(arm), _corrected("pga-me")) in TEXT


def test_every_quoted_interval_is_tested():
    pattern = r"ratio \d\.\d\d, 95 % bootstrap interval [\d.]+-[\d.]+, \d+ seeds"
    tested = {_interval(_finals(s, a), _finals(s, b)) for s, a, b in QUOTED}
    tested |= {_interval(_corrected(a), _corrected("pga-me")) for a in REEVALUATED}
    tested |= {_interval(_finals(s, a, m), _finals(s, b, m)) for s, a, b, m in RESTATED}
    tested |= {
        _interval(_finals(s, a, m), _finals(s, b, m)) for s, a, b, m in OFFSET_QUOTED
    }
    assert set(re.findall(pattern, TEXT)) <= tested


OFFSET_QUOTED = [(CO_ANT_DEMO, "bd-pga-1", "pga-me", "qd_score_offset")]
"""Offset QD-score ratios the page quotes from runs in reports/run-results."""


@pytest.mark.parametrize(("source", "arm", "against", "metric"), OFFSET_QUOTED)
def test_a_quoted_offset_interval_is_the_runs(source, arm, against, metric):
    quote = _interval(_finals(source, arm, metric), _finals(source, against, metric))
    assert f"on the offset QD-score ({quote})" in TEXT


def test_contrastive_only_ant_omni_demo_remade_its_seeds_and_reach():
    """The remade report's sentences: which BD-aware seeds take off, the
    two that reach PGA-ME's final median and when, and the one seed where
    PGA-ME is barely above MAP-Elites."""
    bd = _finals(CO_ANT_DEMO, "bd-pga-1")
    pga, me = _finals(CO_ANT_DEMO, "pga-me"), _finals(CO_ANT_DEMO, "me")
    high = sorted(v for v in bd.values() if v > max(pga.values()))
    low = sorted(v for v in bd.values() if v <= max(pga.values()))
    assert f"two take off ({_n(high[0])}\n  and {_n(high[1])}".replace("\\n  ", " ")
    assert (
        f"two take off ({_n(high[0])} and {_n(high[1])}, above every PGA-ME seed)"
        in TEXT
    )
    assert f"three stay at {_n(low[0])}-{_n(low[-1])}" in TEXT
    (e,) = [e for e in _reach(CO_ANT_DEMO, "pga-me")[1] if e["arm"] == "bd-pga-1"]
    reached = sorted(int(v) for v in e["per_seed"] if np.isfinite(v))
    assert len(reached) == 2 and e["not_reached"] == 3
    assert f"(after {_n(reached[0])} and {_n(reached[1])} evaluations)" in TEXT
    gaps = {s: pga[s] - me[s] for s in pga}
    assert min(gaps.values()) > 0
    assert f"above MAP-Elites on every seed, by {_n(min(gaps.values()))} on one" in TEXT


def test_reward_offset_ant_the_seeds_that_do_not_take_off():
    """Half the offset seeds take off; of the others, PGA-ME's seed 2 ends
    below every raw run."""
    pga, bd = _finals(OFFSET_ANT, "pga-me"), _finals(OFFSET_ANT, "bd-pga-1")
    raw = [
        *_finals(OFFSET_ANT, "pga-me-raw").values(),
        *_finals(OFFSET_ANT, "bd-pga-1-raw").values(),
    ]
    low, high = min(raw), max(raw)
    took_off = {("pga-me", s) for s, v in pga.items() if v > 1.5 * high}
    took_off |= {("bd-pga-1", s) for s, v in bd.items() if v > 1.5 * high}
    assert took_off == {
        ("pga-me", 0),
        ("pga-me", 3),
        ("pga-me", 4),
        ("bd-pga-1", 3),
        ("bd-pga-1", 4),
    }
    assert pga[2] < low and high < pga[1] < 1.5 * high
    inside = [bd[s] for s in (0, 1, 2)]
    assert all(low <= v <= high for v in inside)
    sentence = (
        f"PGA-ME's seeds 0, 3 and 4 end at {_n(min(pga[0], pga[3], pga[4]))}-"
        f"{_n(max(pga[0], pga[3], pga[4]))}, BD-aware PGA's seeds 3 and 4 at "
        f"{_n(bd[3])} and {_n(bd[4])}"
    )
    assert sentence in TEXT
    assert f"(the ten raw runs end at {_n(low)}-{_n(high)})" in TEXT
    assert (
        f"BD-aware PGA's three end inside the raw arms' range ({_n(min(inside))}-{_n(max(inside))})"
        in TEXT
    )
    assert (
        f"PGA-ME's seed 1 just above it ({_n(pga[1])}) and its seed 2 below every raw run ({_n(pga[2])})"
        in TEXT
    )


THESIS_PGA_ME_1E5 = 226_075
"""The thesis's PGA-ME, sum of fitness at 1e5 evaluations (Fig. 5.2 (a))."""


def test_reward_offset_ant_small_which_pga_me_is_the_thesiss():
    """The bound: no committed ant-omni QD-score ever falls, so the thesis's
    PGA-ME was at most 226 075 at 1e4; bdlab's default is above it on 3 of 5
    seeds, the raw one below it on all 5; and where BD-aware PGA reaches the
    raw PGA-ME's final median."""
    runs = sorted(p.parent for p in RUNS.glob("*/ant-omni/*/*/s*/metrics.csv"))
    for folder in runs:
        scores = [r["qd_score"] for r in _rows(folder)]
        assert np.all(np.diff(scores) >= 0), folder
    written = int(
        re.search(r"in none of the (\d+) ant-omni runs committed by", TEXT)[1]
    )
    assert 165 == written <= len(runs)
    default = _finals(OFFSET_ANT_SMALL, "pga-me")
    raw = _finals(OFFSET_ANT_SMALL, "pga-me-raw")
    above = sorted(v for v in default.values() if v > THESIS_PGA_ME_1E5)
    below = sorted(v for v in default.values() if v <= THESIS_PGA_ME_1E5)
    assert len(above) == 3 and np.median([*default.values()]) > THESIS_PGA_ME_1E5
    assert 0.98 <= below[1] / THESIS_PGA_ME_1E5 < 0.99
    assert 0.97 <= below[0] / THESIS_PGA_ME_1E5 < 0.98
    other = f"other two end 1-2 % below it, at {_n(below[0])} and {_n(below[1])}"
    assert f"({_n(above[0])}-{_n(above[-1])}; the {other})" in TEXT
    assert max(raw.values()) < THESIS_PGA_ME_1E5
    assert (
        f"below it on all 5 ({_n(min(raw.values()))}-{_n(max(raw.values()))})" in TEXT
    )
    target = np.median([*raw.values()])
    reached = []
    for folder in _seeds(*OFFSET_ANT_SMALL, "bd-pga-1").values():
        hits = [r["evaluations"] for r in _rows(folder) if r["qd_score"] >= target]
        reached += hits[:1]
    a, b, c = sorted(reached)
    assert (
        f"final median ({_n(target)}) on 3 of 5 seeds, after {_n(a)}, {_n(b)} and {_n(c)} evaluations"
        in TEXT
    )


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def test_host_speed_is_not_the_instruction_set():
    """pga-me-offset3 ran slower on its AVX512 host than on its AVX2 one."""
    cpu = defaultdict(list)
    for folder in _seeds(*OFFSET, "pga-me-offset3").values():
        m = _manifest(folder)
        cpu[m["torch_cpu_capability"]].append(m["cpu_s"])
    avx2 = f"{_n(min(cpu['AVX2']))}-{_n(max(cpu['AVX2']))}"
    avx512 = f"{_n(min(cpu['AVX512']))}-{_n(max(cpu['AVX512']))}"
    assert min(cpu["AVX512"]) > max(cpu["AVX2"])
    assert f"took {avx2} CPU-s on an AVX2 host, {avx512} on an AVX512 one" in TEXT
    assert (
        f"took {avx2} CPU-s a run on the AVX2 host of 2026-12-18 and {avx512} on the AVX512"
        in TEXT
    )


def _at(rows, t: float, column: str = "qd_score") -> float:
    return float(
        np.interp(t, [r["wall_time_s"] for r in rows], [r[column] for r in rows])
    )


def test_dcrl_me_beats_bd_pga_dc_at_equal_wall_time():
    """At each DCRL-ME run's end, against bd-pga-dc at the same wall time."""
    dcrl = [_rows(p) for p in _seeds(*SUCC_PT, "dcrl-me").values()]
    dc = [_rows(p) for p in _seeds(*SUCC_PT, "bd-pga-dc").values()]
    hosts = {
        (m["cpu_model"], m["torch_cpu_capability"], m["git_sha"])
        for arm in ("dcrl-me", "bd-pga-dc")
        for m in map(_manifest, _seeds(*SUCC_PT, arm).values())
    }
    assert len(hosts) == 1
    wins = sum(
        float(a[-1]["qd_score"] > _at(b, a[-1]["wall_time_s"]))
        for a in dcrl
        for b in dc
    )
    ends = [a[-1]["wall_time_s"] for a in dcrl]
    t = float(np.median(ends))
    x, y = [_at(a, t) for a in dcrl], [_at(b, t) for b in dc]
    test = mannwhitneyu(x, y, method="exact")
    evaluations = [_at(b, t, "evaluations") for b in dc]
    assert wins == 89 and test.statistic == 89
    assert 5_500 <= min(evaluations) and max(evaluations) <= 6_250
    assert f"a DCRL-ME run took {_n(min(ends))}-{_n(max(ends))} s" in TEXT
    dc_ends = [b[-1]["wall_time_s"] for b in dc]
    assert f"a bd-pga-dc run {_n(min(dc_ends))}-{_n(max(dc_ends))} s" in TEXT
    assert (
        f"(at the median end, {_n(t)} s: {_n(np.median(x))} against {_n(np.median(y))}; "
        f"U = 89, exact p = {test.pvalue:.4f}" in TEXT
    )
    assert "in 89 of 100 seed pairs" in TEXT


def _cells_above(folder: Path, snapshot: str, threshold: float) -> int:
    archive = np.load(folder / f"archive_{snapshot}.npz")
    return int((archive["fitness"][archive["filled"]] > threshold).sum())


def _top_share(folder: Path) -> float:
    archive = np.load(folder / "archive_final.npz")
    fitness = np.sort(archive["fitness"][archive["filled"]])[::-1]
    return float(fitness[: int(np.ceil(0.1 * len(fitness)))].sum() / fitness.sum())


def test_fig_5_2_good_solutions_on_ant_omni_small():
    """BD-aware PGA's final archives hold fewer cells above each fitness, on
    every seed above 400 and 600."""
    pga = _seeds(*CO_ANT_SMALL, "pga-me").values()
    bd = _seeds(*CO_ANT_SMALL, "bd-pga-1").values()
    medians = {}
    for arm, folders in (("pga", pga), ("bd", bd)):
        counts = [
            [_cells_above(f, "final", t) for t in (200, 400, 600, 800)] for f in folders
        ]
        share = np.median([_top_share(f) for f in folders])
        medians[arm] = [*(_n(v) for v in np.median(counts, axis=0)), f"{share:.3f}"]
    assert "| PGA-ME | " + " | ".join(medians["pga"]) + " |" in RESULTS
    assert "| BD-aware PGA | " + " | ".join(medians["bd"]) + " |" in RESULTS
    for threshold in (400, 600):
        p = [_cells_above(f, "final", threshold) for f in pga]
        b = [_cells_above(f, "final", threshold) for f in bd]
        assert min(p) > max(b)
        assert (
            f"{min(p)}-{max(p)} against {min(b)}-{max(b)} above {threshold}"
            in TEXT.replace("; ", " ")
        )
    half = [
        int(np.median([_cells_above(f, "5000", 400) for f in arm])) for arm in (pga, bd)
    ]
    assert f"(above 400: {half[0]} against {half[1]})" in TEXT


def _rate(folder: Path, op: str, what: str) -> float:
    rows = _rows(folder)
    return sum(r[f"{op}_{what}"] for r in rows) / sum(
        r[f"{op}_candidates"] for r in rows
    )


def test_fig_4_3_the_walker_ga_improves_more_often_than_its_pg():
    walker = list(_seeds(*WALKER, "pga-me").values())
    ant = list(_seeds(*CO_ANT_SMALL, "pga-me").values())
    ga = [_rate(f, "ga", "improvements") for f in walker]
    pg = [_rate(f, "pg", "improvements") for f in walker]
    assert sum(g > p for g, p in zip(ga, pg, strict=True)) == 4
    assert (
        f"{np.median(ga):.3f} an evaluation against {np.median(pg):.3f}, on 4 of 5 seeds"
        in TEXT
    )
    assert f"improve an elite at {np.median(ga):.3f} an evaluation" in TEXT
    assert (
        f"fill a new cell at {np.median([_rate(f, 'ga', 'new_cells') for f in walker]):.3f}"
        in TEXT
    )
    walker_pg = np.median(pg)
    ant_pg = np.median([_rate(f, "pg", "improvements") for f in ant])
    assert (
        f"improve {walker_pg:.3f} elites each on the walker, {ant_pg:.3f} on the ant"
        in TEXT
    )


CHECKS = [
    # (run folder, the capability it recorded, the sha256 prefix a doc quotes)
    ("reward_offset/point-omni/small/pga-me/s0", "AVX2", None),
    ("reward_offset/point-omni/small/bd-pga-1/s0", "AVX512", "a2b9970a"),
    ("successors/ant-omni/demo/dcg-me/s0", "AVX512", "d44a0d7c"),
    ("tasks/walker/small/me/s0", "AVX2", "b5bc122a"),
]


@pytest.mark.parametrize(
    ("run", "capability", "sha"), CHECKS, ids=[c[0] for c in CHECKS]
)
def test_a_cross_instruction_set_check_names_its_run(run, capability, sha):
    """The README's checks name runs whose manifests record the capability
    and the final archive's hash the check compared against."""
    m = _manifest(RUNS / run)
    assert m["torch_cpu_capability"] == capability
    if sha is not None:
        assert m["slimmed"]["archive_final_sha256"].startswith(sha)
        assert f"`{sha}…`" in RUNS_README


@pytest.mark.parametrize(
    "report",
    [
        "reward_offset_ant/2026-12-24_3c148c6_ant-omni_demo",
        "tasks/2026-12-24_545041f_walker+ant-omni_small",
        "contrastive_only/2026-12-25_f9c1f30_point-omni_small",
        "contrastive_only/2026-12-25_86b24e1_point-omni_demo",
    ],
)
def test_the_reports_from_several_commits_are_named_with_their_commits(report):
    commits = json.loads((REPORTS / report / "manifest.json").read_text())[
        "run_commits"
    ]
    assert len(commits) > 1
    assert "(" + ", ".join(sorted(c[:7] for c in commits)) + ")" in _text(RUNS_README)


def test_only_the_reports_named_come_from_several_commits():
    several = {
        p.parent.parent.name
        for p in REPORTS.glob("*/*/manifest.json")
        if len(json.loads(p.read_text()).get("run_commits", [])) > 1
    }
    assert several == {"reward_offset_ant", "tasks", "contrastive_only"}


# The older reports whose runs were not kept and that the page still quotes
# (contrastive_only's superseded Xeon ant-omni demo report, and the
# withdrawn greedy_actors and greedy_slots point-omni reports, for the record):
# their numbers come from their tidy metrics.csv and are restated in each
# folder's uncertainty.md.
GA_PT = ("greedy_actors/2026-12-13_f09a219_point-omni_small", "point-omni")
GS_PT = ("greedy_slots/2026-12-14_840a38a_point-omni_small", "point-omni")
SLOTS = ["bd-pga-4-shared", "bd-pga-4-extra", "bd-pga-16-shared", "bd-pga-16-extra"]

RESTATED = [
    (CO_ANT_DEMO_OLD, "bd-pga-1", "pga-me", "qd_score_offset"),
    (GA_PT, "bd-pga-1", "pga-me", "qd_score"),
    (GA_PT, "bd-pga-16", "pga-me", "qd_score"),
    *((GS_PT, arm, "bd-pga-1", "qd_score") for arm in SLOTS),
]


def _pairs(source, arm, against, metric="qd_score"):
    """The two arms' final values, each in seed order (the same seeds)."""
    x, y = _finals(source, arm, metric), _finals(source, against, metric)
    assert sorted(x) == sorted(y)
    return [x[s] for s in sorted(x)], [y[s] for s in sorted(x)]


@pytest.mark.parametrize(
    ("source", "arm", "against", "metric"),
    RESTATED,
    ids=[f"{s[0]}-{a}-{b}-{m}" for s, a, b, m in RESTATED],
)
def test_a_quoted_interval_of_an_older_report_is_its_uncertainty_md(
    source, arm, against, metric
):
    x, y = _pairs(source, arm, against, metric)
    ratio, low, high = ratio_interval(x, y)
    assert _quote(ratio, low, high, len(x)) in TEXT
    name = {"qd_score": "QD-score", "qd_score_offset": "offset QD-score"}[metric]
    row = f"| {name} | {arm} | "
    cell = f"| {ratio:.2f} [{low:.2f}, {high:.2f}] |"
    table = (REPORTS / source[0] / "uncertainty.md").read_text().splitlines()
    assert any(line.startswith(row) and cell in line for line in table)


ARMS = {"contrastive_only": ("me", "pga-me", "bd-pga-1")}
"""The arms of an ablation whose reach the page quotes, in its file's order."""


def _tidy(source) -> list[dict]:
    """The tidy rows (arm, task, seed and each metrics.csv column) of
    ``source``: the runs in reports/run-results, or an old report's tidy
    metrics.csv."""
    from bdlab.ablation.restate import read_tidy

    if len(source) == 2:
        return read_tidy(REPORTS / source[0] / "metrics.csv")
    ablation, task, _ = source
    return [
        {"arm": arm, "task": task, "seed": seed, **row}
        for arm in ARMS[ablation]
        for seed, folder in _seeds(*source, arm).items()
        for row in _rows(folder)
    ]


def _reach(source, base: str):
    from bdlab.ablation.stats import reach_table

    task = source[1]
    return reach_table(_tidy(source), task, base)


REACH = [
    (CO_PT_SMALL, "pga-me", "bd-pga-1"),
    (CO_PT_DEMO, "pga-me", "bd-pga-1"),
    (CO_PT_DEMO, "pga-me", "me"),
    (CO_ANT_DEMO_OLD, "pga-me", "bd-pga-1"),
]


@pytest.mark.parametrize(
    ("source", "base", "arm"), REACH, ids=["-".join((*r[0], r[2])) for r in REACH]
)
def test_a_quoted_evaluations_to_reach_is_the_reports(source, base, arm):
    (e,) = [e for e in _reach(source, base)[1] if e["arm"] == arm]
    high = "not reached" if np.isinf(e["ci"][1]) else _n(e["ci"][1])
    assert (
        f"after {_n(e['median'])} evaluations, {e['median'] / e['budget']:.2f} of the "
        f"budget (95 % bootstrap interval {_n(e['ci'][0])} to {high}, {e['seeds']} seeds)"
        in TEXT
    )
    if e["not_reached"]:
        assert f"by {e['seeds'] - e['not_reached']} of {e['seeds']} seeds" in TEXT


def test_the_quoted_reach_of_map_elites_and_of_every_m():
    target, table = _reach(CO_PT_SMALL, "pga-me")
    me = next(e for e in table if e["arm"] == "me")
    assert all(e["not_reached"] == 0 for e in table[1:])
    assert f"final median QD-score ({_n(target)})" in TEXT
    assert (
        f"MAP-Elites takes {_n(me['median'])} ({me['median'] / me['budget']:.2f})"
        in TEXT
    )
    others = _reach(GA_PT, "pga-me")[1][1:]
    assert all(e["not_reached"] == 0 for e in others)
    shares = [e["median"] / e["budget"] for e in others]
    assert others[0]["arm"] == "bd-pga-1" and min(shares) == shares[0]
    assert (
        f"after {min(shares):.2f}-{max(shares):.2f} of the budget (M = 1 first, after "
        f"{_n(others[0]['median'])} evaluations)" in TEXT
    )
    table = _reach(GS_PT, "bd-pga-1")[1]
    reached = sum(e["seeds"] - e["not_reached"] for e in table if e["arm"] in SLOTS)
    assert f"of the 40 runs with 4 or 16 actors only {reached} reach" in TEXT


def _paired(source, arm, against):
    """(W, p) of the Wilcoxon test the reports use and Spearman's rho."""
    from scipy.stats import spearmanr

    from bdlab.ablation.stats import wilcoxon

    x, y = _pairs(source, arm, against)
    return (*wilcoxon(x, y), round(float(spearmanr(x, y)[0]), 2))


def test_the_quoted_paired_tests_and_ratios_of_greedy_slots():
    tests = [_paired(GS_PT, arm, "bd-pga-1") for arm in SLOTS]
    p, rho = sorted(t[1] for t in tests), sorted(t[2] for t in tests)
    assert f"(p {p[0]:.4f}-{p[-1]:.4f}," in TEXT
    assert f"rho over the seeds +{rho[0]:.2f} to +{rho[-1]:.2f}" in TEXT
    ratios = [ratio_interval(*_pairs(GS_PT, arm, "bd-pga-1")) for arm in SLOTS]
    assert all(high < 1 for _, _, high in ratios)
    low, high = min(r for r, _, _ in ratios), max(r for r, _, _ in ratios)
    assert (
        f"(ratios {low:.2f}-{high:.2f}, each 95 % bootstrap interval below 1;" in TEXT
    )
    below = f"{round(100 * (1 - high))}-{round(100 * (1 - low))} %"
    assert f"end {below} below M = 1" in TEXT and f"by {below} in QD-score" in TEXT


def test_the_quoted_paired_tests_of_five_seeds_are_at_their_floor():
    actors = [_paired(GA_PT, f"bd-pga-{m}", "pga-me") for m in (1, 3, 4, 8, 16)]
    assert {(w, round(p, 4)) for w, p, _ in actors} == {(0.0, 0.0625)}
    rho = sorted(t[2] for t in actors)
    assert f"negative ({rho[0]:.2f} to {rho[-1]:.2f})" in TEXT
    me, bd = (_paired(CO_PT_SMALL, arm, "pga-me") for arm in ("me", "bd-pga-1"))
    assert {(w, round(p, 4)) for w, p, _ in (me, bd)} == {(0.0, 0.0625)}
    assert (
        f"seeds is {me[2]:+.2f} (MAP-Elites) and {bd[2]:+.2f} (BD-aware PGA): sharing"
        in TEXT
    )
