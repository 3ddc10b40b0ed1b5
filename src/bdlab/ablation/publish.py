"""A report folder: built aside, filled, finalised, listed in the index.

``reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>/`` holds the
executed ``ablation_report`` notebook and its HTML export, ``stats.md``, the
tidy ``metrics.csv``, ``headline.json``, the figures and the report's
``manifest.json``; ``reports/index.md`` lists every report. A report folder
that holds a ``WITHDRAWN.md`` (written by hand: why, and the command that
would make it again) is listed apart, under "Withdrawn", never as a current
report.

The HTML export is sanitised (:func:`export_html`): the ablation's
description and its arms' labels are the file author's text, shown as text,
never run as HTML or script. A report whose manifest is damaged is left out
of ``index.md`` with a warning; it never stops a later report.
"""

from __future__ import annotations

import contextlib
import fcntl
import html
import os
import shutil
import sys
from datetime import datetime
from pathlib import Path

from bdlab import migrate
from bdlab.ablation.markdown import stats_markdown
from bdlab.ablation.provenance import (
    notebook_record,
    provenance_markdown,
    report_manifest,
    reproduce_command,
    run_provenance,
    runs_fingerprint,
)
from bdlab.ablation.stats import headline
from bdlab.ablation.tables import markdown_text
from bdlab.ablation.tidy import write_table
from bdlab.io import (
    RunFolderError,
    read_bytes,
    read_json_object,
    refuse_symlink,
    strip_paths,
    without_images,
    write_bytes,
    write_json,
)
from bdlab.manifest import git_state, project_root

REPORT_LOCK_NAME = ".report.lock"
"""The lock file of a reports folder (``reports/.report.lock``)."""
WITHDRAWN_NAME = "WITHDRAWN.md"
"""A withdrawn report's note in its folder: its first line is the reason
``index.md`` shows."""


@contextlib.contextmanager
def report_step(reports_dir: Path, ablation):
    """Hold ``<reports>/.report.lock`` (an exclusive ``flock``) for a report
    step, from :func:`new_report_folder` to :func:`finalise_report`: two
    ablates that reach their report steps together (on other runs folders)
    take turns, the second naming its report after the first's (``-2``)
    instead of building in the same partial folder. A process that dies drops
    the lock. The lock sits beside ``index.md``, not among an ablation's
    reports, whose folder holds reports only.

    Args:
        reports_dir: where reports go.
        ablation: the ablation (named in the line printed while waiting).

    Raises:
        RunFolderError: the lock file is a symbolic link.
    """
    folder = Path(reports_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = refuse_symlink(folder / REPORT_LOCK_NAME)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(
                f"waiting for another report step in {folder} to end "
                f"(this one: {ablation.name})",
                flush=True,
            )
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # drops the lock


def new_report_folder(reports_dir: Path, ablation) -> tuple[Path, Path]:
    """A new report's name and the hidden folder it is built in.

    The name is ``reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>``
    (an existing report is never reused: a ``-2``, ``-3`` ... suffix); the
    folder, ``.<name>.partial`` beside it, is created empty.
    :func:`finalise_report` renames it to the name once the report is whole,
    so a stopped report step leaves no half-made report (its partial folder is
    removed by the next report step of that name).

    Args:
        reports_dir: where reports go.
        ablation: the ablation.

    Returns:
        ``(final, partial)``.
    """
    state = git_state(project_root())
    sha = (state["git_sha"] or "nogit")[:7] + ("-dirty" if state["git_dirty"] else "")
    date = datetime.now().strftime("%Y-%m-%d")
    tasks = "+".join(ablation.tasks)
    base = Path(reports_dir) / ablation.name / f"{date}_{sha}_{tasks}_{ablation.budget}"
    folder, k = base, 1
    while folder.exists():
        k += 1
        folder = base.with_name(f"{base.name}-{k}")
    partial = folder.with_name(f".{folder.name}.partial")
    if partial.exists():  # left by a report step that was stopped
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    return folder, partial


def write_report_files(
    folder: Path, ablation, rows, runs_dir: Path, started, parameters
) -> None:
    """Write everything but the notebook's own outputs and the figures: the
    tidy table (metrics.csv), stats.md, headline.json and the manifest.

    Args:
        folder: the report folder.
        ablation: the ablation.
        rows: the tidy table.
        runs_dir: the runs' folder.
        started: when the ablation started (Unix time).
        parameters: the report notebook's parameters, for the manifest.
    """
    runs = run_provenance(ablation, runs_dir)
    write_table(folder / "metrics.csv", rows)
    commits = {r["git_sha"] for r in runs if r.get("git_sha")}
    where = (
        "at each run's commit (its manifest.json's `git_sha`; the report "
        "manifest's `run_commits`)"
        if len(commits) > 1
        else "at the runs' commit"
    )
    text = (
        f"# {ablation.name}\n\n{html.escape(ablation.description, quote=False)}\n\n"
        f"Budget `{ablation.budget}`, seeds {list(ablation.seeds)}, baseline "
        f"`{ablation.baseline}`. {provenance_markdown(runs)} Made again (runs "
        f"that exist are skipped) with `{reproduce_command(ablation)}` {where}; "
        "on the same instruction set (the manifests' `torch_cpu_capability`) "
        "and lock the runs come out bit-identical.\n\n"
        + stats_markdown(rows, ablation.tasks, ablation, runs_dir)
    )
    write_bytes(folder / "stats.md", text.encode())
    write_json(folder / "headline.json", headline(rows, ablation.tasks))
    write_json(
        folder / "manifest.json", report_manifest(ablation, started, parameters, runs)
    )


def finalise_report(
    folder: Path, paths, run_notebooks=(), final=None, identity=None
) -> Path:
    """Finish a report built aside.

    Add ``identity`` to its manifest, copy the runs' executed notebooks in
    (without their images), remove machine paths from every notebook, export
    the report to HTML without code (its figures are the report's PNG files,
    linked, so each is stored once), rename the folder to ``final`` (see
    :func:`new_report_folder`), and list the report in ``<reports>/index.md``.

    Args:
        folder: the (partial) report folder.
        paths: machine paths to remove from the notebooks.
        run_notebooks: the runs' executed notebooks.
        final: the report's name (None: keep ``folder``).
        identity: :func:`report_identity`, for the manifest (None: none).

    Returns:
        The report's folder.
    """
    import nbformat

    if identity is not None:
        manifest = read_json_object(folder / "manifest.json", "the report's manifest")
        write_json(folder / "manifest.json", {**manifest, **identity})

    for source in run_notebooks:
        # runs/<ablation>/<task>/<budget>/<arm>/s<k>.run_experiment.ipynb
        arm, task = source.parent.name, source.parents[2].name
        target = folder / "notebooks" / f"{task}_{arm}_{source.name}"
        target.parent.mkdir(exist_ok=True)
        nb = without_images(nbformat.reads(source.read_text(), as_version=4))
        text = strip_paths(nbformat.writes(nb), [*paths, folder.resolve()])
        write_bytes(target, text.encode())
    nb_path = folder / "ablation_report.ipynb"
    text = strip_paths(nb_path.read_text(), [*paths, folder.resolve()])
    write_bytes(nb_path, text.encode())
    html = export_html(nbformat.reads(text, as_version=4))
    write_bytes(folder / "index.html", html.encode())
    if final is not None:
        os.rename(folder, final)
        folder = Path(final)
    update_index(folder.parents[1])
    return folder


def report_identity(ablation, runs_dir: Path, notebooks: dict[str, Path]) -> dict:
    """What a report of ``ablation`` is made from, for its manifest: the
    notebooks that ran (``notebooks``: path from the current folder, whether
    bdlab's own, sha256) and the fingerprint of everything it shows
    (``runs_fingerprint``, :func:`bdlab.ablation.provenance.runs_fingerprint`).

    Args:
        ablation: the ablation.
        runs_dir: the runs' folder.
        notebooks: each notebook's name and path
            (:func:`bdlab.ablation.kernels.notebook_path`).

    Returns:
        ``{"notebooks": ..., "runs_fingerprint": ...}``.
    """
    record = notebook_record(notebooks)
    fingerprint = runs_fingerprint(ablation, runs_dir, record)
    return {"notebooks": record, "runs_fingerprint": fingerprint}


def up_to_date_report(reports_dir: Path, ablation, identity: dict) -> Path | None:
    """The newest report of ``ablation`` in ``reports_dir`` made from exactly
    what a new one would show (the same ``runs_fingerprint``), or None.
    Reports being built, reports without a fingerprint (made before bdlab
    recorded one) and damaged manifests never match.

    Args:
        reports_dir: where reports go.
        ablation: the ablation.
        identity: :func:`report_identity` of the report to make.

    Returns:
        The report's folder (under ``reports_dir``), or None.
    """
    found = []
    for manifest in Path(reports_dir).glob(f"{ablation.name}/*/manifest.json"):
        if manifest.parent.name.startswith("."):  # being built, or stopped
            continue
        try:
            m = read_json_object(manifest, "a report's manifest")
        except RunFolderError:
            continue  # update_index warns of it
        if m.get("runs_fingerprint") == identity["runs_fingerprint"]:
            found.append((str(m.get("finished", "")), manifest.parent))
    return max(found)[1] if found else None


def export_html(notebook) -> str:
    """The report notebook as HTML without code, its user text escaped.

    Markdown and HTML outputs and cells go through nbconvert's sanitiser
    (bleach): tags outside a short safe list (``<script>``, ``<img
    onerror=...>``, ``<iframe>`` ...) come out as text and scripts are
    dropped, so an ablation file's ``description`` or an arm's ``label``
    cannot run when the report is opened.

    Args:
        notebook: the executed report (an ``nbformat`` node).

    Returns:
        The HTML page.
    """
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(
        exclude_input=True,
        exclude_input_prompt=True,
        exclude_output_prompt=True,
        sanitize_html=True,
        filters={"clean_html": clean_html},
    )
    html, _ = exporter.from_notebook_node(notebook)
    return html


SAFE_TAGS = (
    "a", "abbr", "b", "blockquote", "br", "code", "del", "div", "em", "h1",
    "h2", "h3", "h4", "h5", "h6", "hr", "i", "img", "li", "ol", "p", "pre",
    "span", "strong", "sub", "sup", "table", "tbody", "td", "th", "thead",
    "tr", "ul",
)  # fmt: skip
"""The tags a report's HTML keeps (what markdown makes); any other is text."""
SAFE_ATTRIBUTES = {
    "*": ["class", "id"],
    "a": ["href", "title"],
    "img": ["src", "alt", "title"],
    "th": ["align", "style"],
    "td": ["align", "style"],
}
"""The attributes it keeps (no ``on...`` handler, no ``javascript:`` link)."""


def clean_html(element) -> str:
    """``element`` (HTML) with every tag and attribute outside
    :data:`SAFE_TAGS` and :data:`SAFE_ATTRIBUTES` escaped (nbconvert's own
    ``clean_html`` filter, with the tags that markdown makes kept)."""
    import bleach
    from bleach.css_sanitizer import CSSSanitizer

    text = element.decode() if isinstance(element, bytes) else str(element)
    return bleach.clean(
        text,
        tags=SAFE_TAGS,
        attributes=SAFE_ATTRIBUTES,
        css_sanitizer=CSSSanitizer(allowed_css_properties=["text-align"]),
    )


def _headline_text(head) -> str:
    parts = []
    for task, arms in head.items():
        shown = ", ".join(
            f"{a['arm']} {a['qd_score']:,.0f} ({a['coverage_frac']:.2f})" for a in arms
        )
        parts.append(f"{task}: {shown}")
    return "; ".join(parts)


def update_index(reports_dir: Path) -> None:
    """Rewrite ``<reports>/index.md``: every report, newest first, with its
    headline numbers (median final QD-score and coverage per arm), linking its
    index.html, stats.md and, where :mod:`bdlab.ablation.restate` wrote one,
    uncertainty.md. Of reports of the same ablation, tasks, budget, seeds and arms,
    only the newest is current; every older one stays listed, marked
    superseded by it. A report whose folder holds a ``WITHDRAWN.md``
    (:func:`withdrawn_reason`) is listed in a "Withdrawn" section of its own,
    after the others, with that file's first line and a link to it: it is
    never current, so never the index's first (headline) report, and it
    still supersedes the older reports of its group, which it remade.

    Args:
        reports_dir: the reports folder (``reports``).
    """
    reports_dir = Path(reports_dir)
    entries = []
    for manifest_path in sorted(reports_dir.glob("*/*/manifest.json")):
        folder = manifest_path.parent
        if folder.name.startswith("."):  # a report being built (or stopped)
            continue
        entry = _index_entry(folder)
        if entry is not None:
            entries.append(entry)
    entries.sort(key=lambda e: e[0], reverse=True)
    newest = {}
    for _, group, folder, _, _ in entries:
        newest.setdefault(group, folder)
    lines = [
        "# Reports",
        "",
        "Median final QD-score (coverage fraction) per arm, arms in the ablation "
        "file's order; newest first. A report is superseded by a newer one of the "
        "same ablation, tasks, budget, seeds and arms; it stays here and in its "
        "folder. Withdrawn reports are listed apart, at the end.",
        "",
    ]
    withdrawn = []
    for _, group, folder, m, head in entries:
        line = _index_line(reports_dir, folder, m, head, newest[group])
        reason = _withdrawn_or_warn(folder)
        if reason is None:
            lines.append(line)
        else:
            link = folder.relative_to(reports_dir).as_posix()
            withdrawn.append(
                f"{line}. Withdrawn ([why]({link}/{WITHDRAWN_NAME})): {reason}"
            )
    if withdrawn:
        lines += [
            "",
            "## Withdrawn",
            "",
            "Reports that are kept for the record but no longer stand as results: "
            f"each folder's {WITHDRAWN_NAME} says why and how to make the report "
            "again.",
            "",
            *withdrawn,
        ]
    write_bytes(reports_dir / "index.md", ("\n".join(lines) + "\n").encode())


def _index_line(reports_dir: Path, folder: Path, m: dict, head, current: Path) -> str:
    """One report's line of ``index.md``: its links, budget, seeds and headline
    numbers, and the report that supersedes it when ``current`` is another."""
    link = folder.relative_to(reports_dir).as_posix()
    shown = f"[stats]({link}/stats.md)"
    if (folder / "uncertainty.md").is_file():  # bdlab.ablation.restate's
        shown += f", [uncertainty]({link}/uncertainty.md)"
    line = (
        f"- [{m['ablation']} / {folder.name}]({link}/index.html) "
        f"({shown}): budget {m['budget']}, seeds "
        f"{len(m['seeds'])}. QD-score (coverage): {_headline_text(head)}"
    )
    if current != folder:
        rel = current.relative_to(reports_dir).as_posix()
        line += f". **Superseded by [{current.name}]({rel}/index.html).**"
    return line


def _withdrawn_or_warn(folder: Path) -> str | None:
    """:func:`withdrawn_reason`, with a note that cannot be read counted as
    withdrawn (one warning line) rather than ending the index."""
    try:
        return withdrawn_reason(folder)
    except (RunFolderError, OSError) as err:
        print(f"bdlab: warning: {err}; that report is listed as withdrawn",
              file=sys.stderr)  # fmt: skip
        return f"(its {WITHDRAWN_NAME} cannot be read)"


def withdrawn_reason(folder: Path) -> str | None:
    """The reason a report was withdrawn, as ``index.md`` shows it, or None
    when its folder holds no ``WITHDRAWN.md``.

    The reason is the file's first non-blank line, a leading markdown heading
    mark dropped, with the characters that would make markdown or HTML of it
    escaped (:func:`markdown_text`): the note is hand-written text, shown as
    text.

    Args:
        folder: a report folder.

    Returns:
        The escaped first line ("(no reason given)" for an empty note), or None.

    Raises:
        bdlab.io.RunFolderError: ``WITHDRAWN.md`` is a symbolic link.
        OSError: it cannot be read.
    """
    path = Path(folder) / WITHDRAWN_NAME
    if not path.exists() and not path.is_symlink():
        return None
    text = read_bytes(path).decode("utf-8", errors="replace")
    first = next((t.strip() for t in text.splitlines() if t.strip()), "")
    first = first.lstrip("#").strip()
    return markdown_text(first) if first else "(no reason given)"


def _index_entry(folder: Path):
    """``(finished, group, folder, manifest, headline)`` of the report in
    ``folder`` for :func:`update_index`, or None (with a warning) when its
    manifest.json or headline.json is damaged."""
    manifest = folder / "manifest.json"
    try:
        m = read_json_object(manifest, "a report's manifest")
        head_path = folder / "headline.json"
        head = {}
        if head_path.exists():
            head = read_json_object(head_path, "a report's headline")
        head = migrate.headline(head)
        _headline_text(head)  # the numbers index.md shows are there
        kinds = {"ablation": str, "budget": str, "tasks": list, "seeds": list}
        for key, kind in kinds.items():
            if not isinstance(m.get(key), kind):
                raise ValueError(f"no {key} ({kind.__name__})")
        arms = tuple(a.get("name", "") for a in m.get("arms", []))
        group = (m["ablation"], tuple(m["tasks"]), m["budget"], tuple(m["seeds"]), arms)
        hash(group)
    except RunFolderError as err:
        why = str(err)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        why = f"{manifest} is damaged ({err})"
    else:
        return str(m.get("finished", "")), group, folder, m, head
    print(f"bdlab: warning: {why}; that report is left out of index.md",
          file=sys.stderr)  # fmt: skip
    return None
