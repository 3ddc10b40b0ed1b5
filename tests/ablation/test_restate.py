"""bdlab.ablation.restate: a report's intervals, paired tests and evaluations
to reach, written from its own metrics.csv into a new uncertainty.md."""

import json
import re
import shutil
from pathlib import Path

import pytest

from bdlab.ablation.markdown import effect_markdown, reach_markdown
from bdlab.ablation.restate import read_tidy, restate
from bdlab.ablation.stats import effect_table
from bdlab.ablation.tidy import write_table

ROOT = Path(__file__).parents[2]
COMMITTED = ROOT / "reports/contrastive_only/2026-12-25_7bc9eb4_ant-omni_small"
"""A report made from runs kept in reports/run-results: its stats.md was
written from the runs' folders (tidy.collect), not from its metrics.csv."""

PACE = {"base": [3.0, 4.0, 5.0, 6.0, 7.0], "arm": [6.0, 5.0, 9.0, 8.0, 12.0]}
"""Per arm, each seed's QD-score gain per generation."""


def _rows(pace=PACE, task="point-omni"):
    """Two arms, five seeds, ten generations of 100 evaluations: QD-score
    ``pace * (generation + 1) + seed``, coverage and median fitness beside it,
    in the types tidy.collect gives (seed an int, the rest floats)."""
    rows = []
    for arm, paces in pace.items():
        for seed, p in enumerate(paces):
            for g in range(10):
                qd = p * (g + 1) + seed
                rows.append(
                    {
                        "arm": arm,
                        "task": task,
                        "seed": seed,
                        "generation": float(g),
                        "evaluations": 100.0 * (g + 1),
                        "qd_score": qd,
                        "qd_score_offset": qd,
                        "coverage_frac": qd / 200,
                        "filled_cells": float(g + 1),
                        "max_fitness": p,
                        "median_fitness": p / 2 + 0.1 * seed,
                    }
                )
    return rows


def _report(folder: Path, rows, arms=("base", "arm"), baseline="base") -> Path:
    """A report folder holding ``rows`` as its metrics.csv and a manifest."""
    folder.mkdir(parents=True)
    write_table(folder / "metrics.csv", rows)
    manifest = {
        "ablation": "toy",
        "arms": [{"name": a, "label": None, "settings": {}} for a in arms],
        "baseline": baseline,
        "tasks": list(dict.fromkeys(r["task"] for r in rows)),
        "seeds": sorted({r["seed"] for r in rows}),
        "git_sha": "a" * 40,
        "run_commits": ["b" * 40],
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def test_the_tidy_table_reads_back_as_collect_builds_it(tmp_path):
    rows = _rows()
    write_table(tmp_path / "metrics.csv", rows)
    back = read_tidy(tmp_path / "metrics.csv")
    assert [{k: r[k] for k in rows[0]} for r in back] == rows
    assert all(type(r["seed"]) is int and type(r["qd_score"]) is float for r in back)
    assert back[0]["ai_candidates"] == 0  # migrated as collect migrates


def test_the_effect_numbers_are_the_effect_tables_on_the_same_rows(tmp_path):
    rows = _rows()
    text = restate(_report(tmp_path / "r", rows)).read_text()
    (entry,) = effect_table(rows, "point-omni", "base")
    # by hand: final QD-scores 10 * pace + seed; medians 83 (arm) and 52 (base)
    assert entry["diff"] == 83.0 - 52.0 and entry["paired"] and entry["p_w"] is not None
    assert "| QD-score | arm | +31 [" in text
    assert "\n".join(effect_markdown(rows, "point-omni", "base")) in text
    assert "\n".join(reach_markdown(rows, "point-omni", "base")) in text
    assert "Wilcoxon" in text and "rho" in text


def test_the_header_says_where_the_numbers_come_from_and_what_is_missing(tmp_path):
    text = restate(_report(tmp_path / "r", _rows())).read_text()
    header = text.split("\n## ", 1)[0]
    assert f"`bdlab restate {tmp_path / 'r'}`" in header
    assert "bdlab at `bbbbbbb`" in header and "at `aaaaaaa`" in header
    assert "bit-identical" in header
    assert "archive snapshots" in header and "calibration" in header
    assert "names no machine" in header
    assert "offset QD-score" not in text  # point-omni here: no offset


def test_an_offset_task_gets_the_offset_tests(tmp_path):
    rows = _rows(task="ant-omni")
    for r in rows:
        r["qd_score_offset"] = r["qd_score"] + 3000 * r["filled_cells"]
    text = restate(_report(tmp_path / "r", rows)).read_text()
    assert "| offset QD-score | arm | 5 vs 5 |" in text  # the Mann-Whitney row
    assert "| offset QD-score | arm | +" in text  # the effect row
    assert "four families" in text
    assert "This folder has no stats.md" in text


def test_an_existing_file_is_kept_identical_or_refused(tmp_path, capsys):
    folder = _report(tmp_path / "r", _rows())
    path = restate(folder)
    first = path.read_text()
    assert restate(folder) == path and path.read_text() == first
    assert "already holds this content" in capsys.readouterr().out
    other = re.sub(r"at commit `[0-9a-f]{7}`", "at commit `0123456`", first, count=1)
    assert other != first
    path.write_text(other)  # restated at another commit: the same numbers
    assert restate(folder) == path and path.read_text() == other
    assert "already holds these numbers" in capsys.readouterr().out
    edited = other.replace("| QD-score | arm | 5 vs 5 |", "| QD-score | arm | 4 vs 5 |")
    path.write_text(edited)
    with pytest.raises(FileExistsError, match="never overwrites"):
        restate(folder)
    assert path.read_text() == edited


def test_a_copied_folder_keeps_its_file_restated_under_the_old_path(tmp_path, capsys):
    path = restate(_report(tmp_path / "r", _rows()))
    copy = shutil.copytree(tmp_path / "r", tmp_path / "copy")
    assert f"`bdlab restate {tmp_path / 'r'}`" in (copy / "uncertainty.md").read_text()
    assert restate(copy) == copy / "uncertainty.md"
    assert "already holds these numbers" in capsys.readouterr().out
    assert (copy / "uncertainty.md").read_bytes() == path.read_bytes()


def test_the_other_files_of_the_folder_are_left_as_they_are(tmp_path):
    folder = _report(tmp_path / "r", _rows())
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    restate(folder)
    after = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert set(after) - set(before) == {"uncertainty.md"}
    assert {k: after[k] for k in before} == before


@pytest.mark.parametrize("name", ["a|b", "a`b", "a b", ""])
def test_a_name_that_would_break_the_markdown_is_refused(tmp_path, name):
    rows = [r | {"arm": name} if r["arm"] == "arm" else r for r in _rows()]
    folder = _report(tmp_path / "r", rows, arms=("base", name))
    with pytest.raises(ValueError, match="no bdlab name"):
        restate(folder)
    assert not (folder / "uncertainty.md").exists()


def test_arms_or_seeds_other_than_the_manifests_are_refused(tmp_path):
    rows = _rows()
    with pytest.raises(ValueError, match="arms"):
        restate(_report(tmp_path / "a", rows, arms=("base", "arm", "third")))
    fewer = [r for r in rows if not (r["arm"] == "arm" and r["seed"] == 4)]
    with pytest.raises(ValueError, match="seeds"):
        restate(_report(tmp_path / "s", fewer))
    with pytest.raises(ValueError, match="baseline"):
        restate(_report(tmp_path / "b", rows, baseline="none"))


def test_a_report_with_committed_runs_gets_its_stats_md_back(tmp_path):
    """The metrics.csv route equals the runs' route: every paragraph and table
    of the restated tasks (final metrics, tests, effect sizes, evaluations to
    reach) is in the stats.md that was written from the runs' folders."""
    folder = tmp_path / COMMITTED.name
    folder.mkdir()
    for name in ("metrics.csv", "manifest.json", "stats.md"):
        shutil.copyfile(COMMITTED / name, folder / name)
    text = restate(folder).read_text()
    stats = (COMMITTED / "stats.md").read_text()
    body = text.split("\n## ", 1)[1]
    paragraphs = [p for p in body.split("\n\n") if not p.startswith("These tests")]
    assert len(paragraphs) >= 12
    assert [p for p in paragraphs if p not in stats] == []
    assert "Size of each difference" in body and "### Evaluations to reach" in body
    assert (
        "These tests, recomputed by today's code (the offset QD-score is a fourth "
        "family): on QD-score, coverage, median fitness, offset QD-score they are "
        "the rows of this folder's stats.md, line for line." in text
    )


TIED = {"base": PACE["base"], "arm": [3.0, 5.0, 9.0, 8.0, 12.0]}
"""Seed 0 of both arms ends at the same values."""


@pytest.mark.parametrize(
    ("pace", "why"),
    [
        (PACE, "."),
        (TIED, ", where final values tie: today's p there is an exact permutation"),
    ],
)
def test_tests_that_differ_from_the_folders_stats_md_are_said_to(tmp_path, pace, why):
    text = restate(_report(tmp_path / "a", _rows(pace))).read_text()
    row = next(
        x for x in text.splitlines() if x.startswith("| coverage | arm | 5 vs 5 |")
    )
    folder = _report(tmp_path / "b", _rows(pace))  # its stats.md: one U changed
    (folder / "stats.md").write_text(
        text.replace(row, row.replace("5 vs 5 | ", "5 vs 5 | 9"))
    )
    said = restate(folder).read_text()
    assert (
        "on QD-score, median fitness they are the rows of this folder's stats.md, "
        f"line for line; on coverage (arm) they differ from stats.md's{why}" in said
    )


RESTATED = [
    pytest.param(  # 60 runs' table: the one that takes seconds
        "greedy_slots/2026-12-14_840a38a_point-omni_small", marks=pytest.mark.slow
    ),
    "greedy_actors/2026-12-13_f09a219_point-omni_small",
    "contrastive_only/2026-12-13_49ea7b4_point-omni_small",
    "contrastive_only/2026-12-13_ea38d10_ant-omni_demo",
    "contrastive_only/2026-12-13_5044c64_point-omni_demo",
]
"""The older reports whose runs were not kept, each with its uncertainty.md."""


@pytest.mark.parametrize("report", RESTATED)
def test_a_committed_uncertainty_md_is_what_restate_gives_today(report, capsys):
    """Restating the folder again leaves its file as it is (the same numbers;
    a difference would be refused, and nothing is written either way)."""
    path = ROOT / "reports" / report / "uncertainty.md"
    before = path.read_bytes()
    assert restate(ROOT / "reports" / report) == path
    assert "already holds" in capsys.readouterr().out
    assert path.read_bytes() == before
