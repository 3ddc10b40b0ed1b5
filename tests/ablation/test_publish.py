"""Report folders and the index (bdlab.ablation.publish)."""

import json
import time

import pytest

from bdlab.ablation import load_ablation
from bdlab.ablation.publish import (
    new_report_folder,
    update_index,
    withdrawn_reason,
)
from bdlab.ablation.tables import markdown_text


def test_index_keeps_superseded_reports_and_marks_them(tmp_path):
    def fake(name, finished, budget="small"):
        folder = tmp_path / "abl" / name
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({
            "ablation": "abl", "tasks": ["point-omni"], "budget": budget,
            "seeds": [0, 1], "finished": finished}))  # fmt: skip
        (folder / "headline.json").write_text(json.dumps(
            {"point-omni": [{"arm": "z", "qd_score": 1.0, "coverage_frac": 0.5},
                            {"arm": "a", "qd_score": 2.0, "coverage_frac": 0.6}]}))  # fmt: skip
        return folder

    fake("old", "2026-12-01T00:00:00+00:00")
    fake("new", "2026-12-02T00:00:00+00:00")
    fake("other", "2026-11-01T00:00:00+00:00", budget="demo")
    update_index(tmp_path)
    text = (tmp_path / "index.md").read_text()
    lines = [line for line in text.splitlines() if line.startswith("- ")]
    assert [line.split("/")[1].split("]")[0].strip() for line in lines] == [
        "new",
        "old",
        "other",
    ]
    assert "(abl/new/index.html)" in lines[0] and "Superseded" not in lines[0]
    assert "**Superseded by [new](abl/new/index.html).**" in lines[1]
    assert "Superseded" not in lines[2]  # another budget: its own current report
    assert "z 1 (0.50), a 2 (0.60)" in lines[0]  # the file's order, one format
    assert "uncertainty" not in text
    (tmp_path / "abl" / "old" / "uncertainty.md").write_text("# restated\n")
    update_index(tmp_path)
    lines = (tmp_path / "index.md").read_text().splitlines()
    old = next(line for line in lines if "abl/old/index.html" in line)
    assert "([stats](abl/old/stats.md), [uncertainty](abl/old/uncertainty.md))" in old
    assert sum("uncertainty" in line for line in lines) == 1


def _fake_report(root, name, finished, budget="small"):
    folder = root / "abl" / name
    folder.mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps({
        "ablation": "abl", "tasks": ["point-omni"], "budget": budget,
        "seeds": [0, 1], "finished": finished}))  # fmt: skip
    (folder / "headline.json").write_text(json.dumps(
        {"point-omni": [{"arm": "a", "qd_score": 2.0, "coverage_frac": 0.6}]}))  # fmt: skip
    return folder


def test_a_withdrawn_report_is_listed_apart_never_as_current(tmp_path):
    _fake_report(tmp_path, "old", "2026-12-01T00:00:00+00:00")
    new = _fake_report(tmp_path, "new", "2026-12-02T00:00:00+00:00")
    _fake_report(tmp_path, "demo", "2026-12-03T00:00:00+00:00", budget="demo")
    (new / "WITHDRAWN.md").write_text(
        "\n# Runs not kept: no *threshold* counts\n\nRemake: `bdlab ablate abl`\n"
    )
    update_index(tmp_path)
    text = (tmp_path / "index.md").read_text()
    current, _, apart = text.partition("\n## Withdrawn\n")
    assert apart, "a Withdrawn section"
    listed = [line for line in current.splitlines() if line.startswith("- ")]
    assert [line.split("](")[1].split("/index")[0] for line in listed] == [
        "abl/demo",
        "abl/old",
    ]  # the newest report is another budget's: "new" is never the headline
    assert "**Superseded by [new](abl/new/index.html).**" in listed[1]
    (line,) = [line for line in apart.splitlines() if line.startswith("- ")]
    assert line.startswith("- [abl / new](abl/new/index.html)")
    assert line.endswith(
        "Withdrawn ([why](abl/new/WITHDRAWN.md)): Runs not kept: no \\*threshold\\* counts"
    )
    assert "Superseded" not in line
    (new / "WITHDRAWN.md").unlink()
    update_index(tmp_path)
    assert "Withdrawn" not in (tmp_path / "index.md").read_text().split("\n", 3)[-1]


def test_a_withdrawal_note_is_shown_as_text(tmp_path):
    folder = _fake_report(tmp_path, "r", "2026-12-01T00:00:00+00:00")
    assert withdrawn_reason(folder) is None
    hostile = '<img src=x onerror="alert(1)"> [x](javascript:alert(1)) `a` | b & c'
    (folder / "WITHDRAWN.md").write_text(hostile + "\nsecond line\n")
    reason = withdrawn_reason(folder)
    assert reason == (
        '&lt;img src=x onerror="alert(1)"&gt; \\[x\\](javascript:alert(1)) '
        "\\`a\\` \\| b &amp; c"
    )
    assert "<" not in reason and "second" not in reason
    assert markdown_text("a\\b  _c_\n~d~") == "a\\\\b \\_c\\_ \\~d\\~"
    update_index(tmp_path)
    index = (tmp_path / "index.md").read_text()
    assert reason in index and "<img" not in index
    (folder / "WITHDRAWN.md").write_text("\n\n")
    assert withdrawn_reason(folder) == "(no reason given)"


def test_a_withdrawal_note_that_is_a_symlink_is_not_followed(tmp_path, capsys):
    folder = _fake_report(tmp_path, "r", "2026-12-01T00:00:00+00:00")
    secret = tmp_path / "secret.txt"
    secret.write_text("do not show me\n")
    (folder / "WITHDRAWN.md").symlink_to(secret)
    update_index(tmp_path)
    index = (tmp_path / "index.md").read_text()
    assert "do not show me" not in index
    assert "(its WITHDRAWN.md cannot be read)" in index.split("## Withdrawn")[1]
    assert "listed as withdrawn" in capsys.readouterr().err


def test_a_report_is_built_aside_and_a_stopped_one_is_never_listed(
    tmp_path, ablation_file
):
    """The report step fills a hidden partial folder that becomes the report
    only when whole; one left by a stopped step is not a report (index.md
    skips it) and the next step of that name starts it afresh."""
    ablation = load_ablation(ablation_file(ablation_file.text))
    reports = tmp_path / "reports"
    final, partial = new_report_folder(reports, ablation)
    assert partial.is_dir() and not final.exists()
    assert partial.name == f".{final.name}.partial" and partial.parent == final.parent
    (partial / "manifest.json").write_text("{half a report")  # stopped mid-step
    update_index(reports)
    assert final.name not in (reports / "index.md").read_text()
    again, fresh = new_report_folder(reports, ablation)
    assert (again, fresh) == (final, partial) and list(fresh.iterdir()) == []
    fresh.rename(final)  # a finished report keeps its name: the next one is -2
    third, _ = new_report_folder(reports, ablation)
    assert third.name == f"{final.name}-2"


def test_a_report_of_the_same_fingerprint_is_up_to_date_and_only_that(
    tmp_path, ablation_file
):
    from bdlab.ablation.publish import up_to_date_report

    ablation = load_ablation(ablation_file())
    reports = tmp_path / "reports"

    def fake(name, finished, **manifest):
        folder = reports / "tiny" / name
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(
            json.dumps({"finished": finished, **manifest})
        )
        return folder

    identity = {"runs_fingerprint": "f" * 64, "notebooks": {}}
    assert up_to_date_report(reports, ablation, identity) is None  # no reports
    fake("old", "2026-12-01T00:00:00+00:00")  # before fingerprints
    fake("other", "2026-12-03T00:00:00+00:00", runs_fingerprint="e" * 64)
    fake(".building.partial", "2026-12-04T00:00:00+00:00", runs_fingerprint="f" * 64)
    (fake("broken", "") / "manifest.json").write_text("{damaged")
    assert up_to_date_report(reports, ablation, identity) is None
    first = fake("first", "2026-12-01T00:00:00+00:00", runs_fingerprint="f" * 64)
    assert up_to_date_report(reports, ablation, identity) == first
    newer = fake("newer", "2026-12-02T00:00:00+00:00", runs_fingerprint="f" * 64)
    assert up_to_date_report(reports, ablation, identity) == newer


def test_finalise_records_the_notebooks_and_the_fingerprint_in_the_manifest(
    tmp_path, ablation_file
):
    import nbformat

    from bdlab.ablation.publish import finalise_report

    ablation = load_ablation(ablation_file())
    final, partial = new_report_folder(tmp_path / "reports", ablation)
    nbformat.write(nbformat.v4.new_notebook(), partial / "ablation_report.ipynb")
    (partial / "manifest.json").write_text(json.dumps({"ablation": "tiny"}))
    identity = {"notebooks": {"run_experiment": {"path": "x"}}, "runs_fingerprint": "f"}
    folder = finalise_report(partial, [tmp_path], final=final, identity=identity)
    assert folder == final
    manifest = json.loads((final / "manifest.json").read_text())
    assert manifest == {"ablation": "tiny", **identity}


def test_two_report_steps_take_turns_and_never_share_a_folder(
    tmp_path, ablation_file, capsys
):
    """Two ablates (other runs folders, one reports folder) that reach the
    report step together: the second waits for the first's lock, then names
    its report after the first's; neither builds in the other's partial."""
    import threading

    from bdlab.ablation.publish import report_step

    ablation = load_ablation(ablation_file(ablation_file.text))
    reports = tmp_path / "reports"
    inside, names = threading.Event(), []

    def first():
        with report_step(reports, ablation):
            final, partial = new_report_folder(reports, ablation)
            inside.set()
            time.sleep(0.5)  # the report notebook runs
            partial.rename(final)
            names.append(final.name)

    thread = threading.Thread(target=first)
    thread.start()
    inside.wait(10)
    with report_step(reports, ablation):
        assert names, "the second step entered while the first held the lock"
        final, partial = new_report_folder(reports, ablation)
    thread.join()
    assert final.name == f"{names[0]}-2" and partial.is_dir()
    assert "waiting for another report step in" in capsys.readouterr().out
    assert sorted(p.name for p in (reports / ablation.name).iterdir()) == [
        f".{final.name}.partial",
        names[0],
    ]  # the ablation's folder holds reports only; the lock is beside index.md
    assert (reports / ".report.lock").is_file()


def test_a_report_lock_that_is_a_symlink_is_refused(tmp_path, ablation_file):
    from bdlab.ablation.publish import report_step
    from bdlab.io import RunFolderError

    ablation = load_ablation(ablation_file(ablation_file.text))
    folder = tmp_path / "reports"
    folder.mkdir(parents=True)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (folder / ".report.lock").symlink_to(victim)
    with pytest.raises(RunFolderError, match="symbolic link"):
        with report_step(tmp_path / "reports", ablation):
            pass
    assert victim.read_text() == "keep"


def test_stats_md_shows_the_files_description_as_text_not_html(
    tmp_path, ablation_file, monkeypatch
):
    """stats.md is read raw too (an editor, a viewer that renders HTML): the
    file author's description is escaped there as in index.html."""
    from bdlab.ablation import publish

    attack = "<script>alert(1)</script> & <b>bold</b>"
    text = ablation_file.text.replace('description = "', f'description = "{attack} ', 1)
    ablation = load_ablation(ablation_file(text))
    monkeypatch.setattr(publish, "run_provenance", lambda *a: [])
    monkeypatch.setattr(publish, "provenance_markdown", lambda runs: "")
    monkeypatch.setattr(publish, "stats_markdown", lambda *a: "")
    monkeypatch.setattr(publish, "headline", lambda *a: {})
    monkeypatch.setattr(publish, "report_manifest", lambda *a: {})
    publish.write_report_files(tmp_path, ablation, [], tmp_path, 0.0, {})
    stats = (tmp_path / "stats.md").read_text()
    assert "<script>" not in stats and "<b>" not in stats
    assert (
        "&lt;script&gt;alert(1)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;" in stats
    )
