"""Where a report's runs came from (bdlab.ablation.provenance)."""

import time

import pytest

from bdlab.ablation import load_ablation
from bdlab.ablation.provenance import (
    provenance_markdown,
    report_manifest,
    reproduce_command,
    run_machines,
)
from bdlab.io import strip_paths


def test_the_reproduce_command_names_the_shipped_file_and_every_override(
    monkeypatch, ablation_file
):
    from pathlib import Path

    shipped = Path(__file__).parents[2] / "ablations" / "successors.toml"
    monkeypatch.chdir(shipped.parents[1])  # the checkout
    ablation = load_ablation(shipped).with_overrides(
        budget="demo", tasks=["ant-omni"], seeds=[0, 1, 2, 3, 4]
    )
    assert reproduce_command(ablation) == (
        "bdlab ablate ablations/successors.toml --task ant-omni --budget demo --seeds 5"
    )
    # seeds that are not 0..N-1 are the file's own: no --seeds
    odd = load_ablation(ablation_file(ablation_file.text.replace("[0, 1]", "[3, 7]")))
    assert reproduce_command(odd, cwd=Path(odd.path).parent) == (
        "bdlab ablate ablation.toml --task point-omni --budget smoke"
    )
    from bdlab.cli import _parser

    args = _parser().parse_args(reproduce_command(ablation).split()[1:])
    assert (args.task, args.budget, args.seeds) == (["ant-omni"], "demo", 5)
    # from outside the checkout (or an installed package) a shipped file goes
    # by its name
    monkeypatch.chdir(Path(odd.path).parent)
    assert reproduce_command(ablation).startswith("bdlab ablate successors --task")


def test_report_texts_name_no_machine_path_not_even_another_checkouts_venv():
    text = (
        '"/tmp/x/wt/.venv/lib/python3.11/site-packages/tqdm/auto.py:21: Warning", '
        "/work/main/.venv/lib/python3.11/site-packages/a.py /work/main/runs/r "
        "/home/ann/notes"
    )
    out = strip_paths(text, ["/work/main"])
    assert out == (
        '"<env>/lib/python3.11/site-packages/tqdm/auto.py:21: Warning", '
        "<env>/lib/python3.11/site-packages/a.py <here>/runs/r <home>/notes"
    )


def test_provenance_names_run_time_cpu_hours_and_every_commit():
    runs = [
        {
            "git_sha": "a" * 40,
            "git_dirty": False,
            "duration_s": 5400.0,
            "cpu_s": 1800.0,
        },
        {"git_sha": "b" * 40, "git_dirty": True, "duration_s": 1800.0, "cpu_s": 1800.0},
    ]
    text = provenance_markdown(runs)
    assert text.startswith("2 runs, 2.00 h of run time in all (1.00 CPU-hours")
    assert "2 commits (aaaaaaa, bbbbbbb)" in text and "1 of them" in text
    runs[0]["cpu_s"] = None  # a run that predates the record: the others' total
    text = provenance_markdown(runs)
    assert "(0.50 CPU-hours in the 1 of 2 runs that recorded it" in text
    runs[1]["cpu_s"] = None
    assert "CPU-hours" not in provenance_markdown(runs)


def test_provenance_names_the_machine_types_the_runs_computed_on(ablation_file):
    intel = {
        "cpu_model": "Intel(R) Xeon(R) Processor",
        "torch_cpu_capability": "AVX512",
    }
    amd = {"cpu_model": "AMD EPYC", "torch_cpu_capability": "AVX2"}
    assert run_machines({**amd, "resumed": [amd]}) == ["AMD EPYC (AVX2)"]
    moved = {**intel, "resumed": [{"generation": 3, **amd}]}  # resumed elsewhere
    assert run_machines(moved) == [
        "Intel(R) Xeon(R) Processor (AVX512)",
        "AMD EPYC (AVX2)",
    ]
    assert run_machines({"git_sha": "a"}) == ["unknown"]  # an older run
    run = {"git_sha": "a" * 40, "git_dirty": False, "duration_s": 60.0, "cpu_s": 50.0}
    one = [{**run, "machines": ["AMD EPYC (AVX2)"]}] * 2
    assert provenance_markdown(one).endswith("; computed on AMD EPYC (AVX2).")
    old = {**run, "machines": ["unknown"]}  # made before runs recorded it
    text = provenance_markdown([one[0], old])
    assert "computed on AMD EPYC (AVX2); 1 of them did not record" in text
    two = [one[0], {**run, "machines": run_machines(moved)}]
    text = provenance_markdown(two)
    assert "on 2 machine types (AMD EPYC (AVX2), Intel(R) Xeon(R) Processor" in text
    assert "machine types" not in provenance_markdown([one[0], old])
    assert "two samples, not one result" in text
    manifest = report_manifest(
        load_ablation(ablation_file(ablation_file.text)), time.time(), {}, runs=two
    )
    assert manifest["runs_from_several_machines"] is True
    assert manifest["run_machines"] == sorted(run_machines(moved))


def _write_manifests(ablation, runs_dir, manifest_of):
    """A manifest.json in each of ``ablation``'s run folders: ``manifest_of(job)``."""
    import json

    for job in ablation.jobs():
        folder = job.folder(runs_dir)
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps(manifest_of(job)))


def _host(platform, *speeds, cpu_s=100.0):
    calibration = [
        {"moment": m, "speed": s}
        for m, s in zip(("start", "end"), speeds, strict=False)
    ]
    return {
        "cpu_model": "AMD EPYC",
        "torch_cpu_capability": "AVX2",
        "platform": platform,
        "cpu_s": cpu_s,
        **({"calibration": calibration} if speeds else {}),
    }


def test_the_compute_lines_say_plainly_that_old_runs_have_no_calibration(
    ablation_file, tmp_path
):
    from bdlab.ablation.provenance import compute_lines

    ablation = load_ablation(ablation_file())
    _write_manifests(ablation, tmp_path, lambda job: _host("Linux-1"))
    text = "\n".join(compute_lines(ablation, tmp_path, "point-omni"))
    assert "All 4 runs name one machine (AMD EPYC (AVX2), Linux-1), but hosts" in text
    assert "None of these 4 runs recorded a host calibration (they predate it)" in text
    assert "no calibrated (equal-compute) view is drawn" in text
    assert "| arm |" not in text


def test_the_compute_lines_split_hosts_and_scale_only_the_agreeing_runs(
    ablation_file, tmp_path
):
    from bdlab.ablation.provenance import compute_lines, run_compute

    ablation = load_ablation(ablation_file())

    def manifest(job):  # bd seed 1 ran on a host twice as fast
        if job.arm.name == "bd" and job.seed == 1:
            return _host("Linux-2", 2.0, 2.1, cpu_s=50.0)
        return _host("Linux-1", 1.0, 1.1, cpu_s=100.0)

    _write_manifests(ablation, tmp_path, manifest)
    runs = run_compute(ablation, tmp_path, "point-omni")
    assert runs[("me", 0)]["calibrated_cpu_s"] == pytest.approx(105.0)
    assert runs[("bd", 1)]["calibrated_cpu_s"] is None
    lines = compute_lines(ablation, tmp_path, "point-omni")
    text = "\n".join(lines)
    assert "The 4 runs came from 2 hosts" in text
    assert "- host A: AMD EPYC (AVX2), Linux-1 (runs per arm: me 2, bd 1)" in lines
    assert "- host B: AMD EPYC (AVX2), Linux-2 (runs per arm: me 0, bd 1)" in lines
    assert "| me | 2 of 2 | 1.05 | 100.00 | 105.00 |" in lines
    assert "| bd | 1 of 2 | 1.05 | 100.00 | 105.00 |" in lines
    assert any(
        line.startswith("- `bd` seed 1: host speed 2.05, outside") for line in lines
    )
    assert lines[-1] == ""


def test_the_reproduce_command_works_from_the_folder_it_ran_in(tmp_path, ablation_file):
    """stats.md's command names the file as seen from where bdlab ablate ran:
    ``ablations/x.toml`` in a checkout or a bdlab init folder, a shipped file
    by its name from anywhere else, any other by its relative path."""
    from pathlib import Path

    root = Path(__file__).parents[2]
    lab = tmp_path / "lab"
    (lab / "ablations").mkdir(parents=True)
    own = lab / "ablations" / "contrastive_only.toml"
    own.write_text((root / "ablations" / "contrastive_only.toml").read_text())
    checkout = load_ablation(root / "ablations" / "contrastive_only.toml")
    mine = load_ablation(own)
    tail = "--task ant-omni --budget small --seeds 5"
    assert reproduce_command(mine, cwd=lab) == (
        f"bdlab ablate ablations/contrastive_only.toml {tail}"
    )
    assert reproduce_command(mine, cwd=tmp_path).startswith(
        "bdlab ablate lab/ablations/contrastive_only.toml --task"
    )
    assert reproduce_command(checkout, cwd=root).startswith(
        "bdlab ablate ablations/contrastive_only.toml --task"
    )
    assert reproduce_command(checkout, cwd=lab).startswith(
        "bdlab ablate contrastive_only --task"
    )
    odd = load_ablation(ablation_file(ablation_file.text, name="my file.toml"))
    command = reproduce_command(odd, cwd=lab)
    relative = Path(odd.path).resolve().relative_to(tmp_path.parent)
    assert command.startswith(f"bdlab ablate '../../{relative.as_posix()}' --task")


def test_the_fingerprint_changes_with_a_run_a_seed_a_notebook_or_the_file(
    tmp_path, ablation_file
):
    import hashlib
    import json
    from pathlib import Path

    from bdlab.ablation.file import NOTEBOOKS
    from bdlab.ablation.provenance import notebook_record, runs_fingerprint

    ablation = load_ablation(ablation_file())
    runs = tmp_path / "runs"
    for job in ablation.jobs():
        job.folder(runs).mkdir(parents=True)
        (job.folder(runs) / "manifest.json").write_text('{"status": "finished"}')
        (job.folder(runs) / "config.json").write_text(json.dumps(job.config.to_dict()))
    paths = {n: NOTEBOOKS / f"{n}.py" for n in ("run_experiment", "ablation_report")}
    record = notebook_record(paths, cwd=tmp_path)
    assert record["run_experiment"]["path"] == "<bdlab>/notebooks/run_experiment.py"
    assert record["run_experiment"]["shipped"] is True
    assert len(record["ablation_report"]["sha256"]) == 64
    first = runs_fingerprint(ablation, runs, record)
    assert runs_fingerprint(ablation, runs, record) == first  # the same inputs
    changed = ablation.jobs()[0].folder(runs) / "manifest.json"
    changed.write_text('{"status": "finished", "cpu_s": 1}')  # a run made again
    second = runs_fingerprint(ablation, runs, record)
    assert second != first
    assert runs_fingerprint(ablation.with_overrides(seeds=[0]), runs, record) != second
    edited = Path(tmp_path / "notebooks" / "run_experiment.py")
    edited.parent.mkdir()
    edited.write_text("# mine\n")
    local = notebook_record({**paths, "run_experiment": edited}, cwd=tmp_path)
    assert local["run_experiment"] == {
        "path": "notebooks/run_experiment.py",
        "shipped": False,
        "sha256": hashlib.sha256(b"# mine\n").hexdigest(),
    }
    assert runs_fingerprint(ablation, runs, local) != second
    described = load_ablation(
        ablation_file(ablation_file.text.replace("two arms", "two arms, again"))
    )
    assert runs_fingerprint(described, runs, record) != second
    import dataclasses

    from bdlab.ablation.file import Reference, ReferenceRow

    row = ReferenceRow("ME", ("me",), (("qd_score", 10.0),))
    cited = dataclasses.replace(
        ablation, reference=Reference("p", "point-omni", 40, (row,))
    )
    assert runs_fingerprint(cited, runs, record) != second
    moved = dataclasses.replace(row, values=(("qd_score", 11.0),))
    recited = dataclasses.replace(
        cited, reference=Reference("p", "point-omni", 40, (moved,))
    )
    assert runs_fingerprint(recited, runs, record) != runs_fingerprint(
        cited, runs, record
    )
    timed = dataclasses.replace(ablation, reach=("bd",))
    assert runs_fingerprint(timed, runs, record) != second


def test_the_printed_command_loads_the_same_ablation_where_it_was_printed(
    tmp_path, monkeypatch, capsys
):
    """bdlab init lab && cd lab && bdlab ablate ablations/contrastive_only.toml
    ...: the command stats.md prints, parsed as bdlab parses it in the folder
    ablate ran in, names the same file and the same runs (from an init
    folder, from a checkout, from above the init folder, and by name)."""
    import shlex
    from pathlib import Path

    from bdlab.ablation import ablation_path
    from bdlab.cli import _parser, main

    root = Path(__file__).parents[2]
    lab = tmp_path / "lab"
    assert main(["init", str(lab)]) == 0
    capsys.readouterr()
    cases = [
        (lab, "ablations/contrastive_only.toml"),
        (root, "ablations/contrastive_only.toml"),
        (tmp_path, "lab/ablations/contrastive_only.toml"),
        (lab, "contrastive_only"),
    ]
    for where, given in cases:
        monkeypatch.chdir(where)
        ablation = load_ablation(ablation_path(given)).with_overrides(
            budget="smoke", tasks=["point-omni"], seeds=range(2)
        )
        command = reproduce_command(ablation)
        assert command == (
            f"bdlab ablate {given} --task point-omni --budget smoke --seeds 2"
        )
        args = _parser().parse_args(shlex.split(command)[1:])
        again = load_ablation(ablation_path(args.file)).with_overrides(
            budget=args.budget, tasks=args.task, seeds=range(args.seeds)
        )
        assert Path(again.path).resolve() == Path(ablation.path).resolve()
        assert [j.config for j in again.jobs()] == [j.config for j in ablation.jobs()]
