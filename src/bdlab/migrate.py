"""Old run folders read as today's: the one module that knows bdlab's history.

A file that an older bdlab wrote is upgraded here when it is read, in memory:
nothing on disk is rewritten, and no other module knows what changed when.
Each function takes what was read and returns it as today's code expects it;
what is already current comes back equal.

==========================  ============================================
what                        changed
==========================  ============================================
config.json                 ``rl.reward_clip`` (one reward policy): a
                            config without it ran unclipped, with the
                            task's offset for contrastive critics only
                            (:func:`config`)
checkpoint state            ``pipeline`` (the pipelined schedule) and
                            ``cpu_s`` (the CPU spent to reach it) were
                            added; its metrics rows as below
                            (:func:`checkpoint_state`)
metrics row                 the conditioned actor's columns (``ai_*``,
                            ``dc_*``) and the descriptor errors were added
                            (:func:`metrics_row`)
run manifest                a resume by a bdlab without checkpoint CPU
                            seconds lost the CPU before a kill or a
                            failure; ``calibration`` (the host's speed)
                            was added: None, not measured
                            (:func:`manifest`)
a report's headline.json    its arms were a dict, not a list in their
                            order (:func:`headline`)
==========================  ============================================

Fields added to the config dataclasses since a config.json was written need
no step here: :meth:`bdlab.config.RunConfig.from_dict` gives them their
defaults, which is how those runs ran.
"""

from __future__ import annotations

import copy

CONTRASTIVE_BEFORE_REWARD_CLIP = ("bd-pga", "bd-pga-explore")
"""The algorithms with a contrastive critic when ``rl.reward_clip`` came
(e6a2707): only they offset the critic's rewards before it."""

CONDITIONED_COLUMNS = tuple(
    f"{op}_{what}" for op in ("ai", "dc")
    for what in ("candidates", "new_cells", "improvements")
)  # fmt: skip
"""The conditioned actor's metrics.csv columns (counts), added after the
critic's; rows written before them had no such offspring (0)."""

DESCRIPTOR_ERROR_COLUMNS = tuple(
    f"{op}_descriptor_error" for op in ("pg", "greedy", "ai", "dc")
)
"""The descriptor-error columns of metrics.csv, added last (NaN: none)."""

NO_LEARNING = {"critic_loss": float("nan"), "mean_q": float("nan"),
               "actor_loss": float("nan")}  # fmt: skip
"""A checkpoint's pipelined training before the pipelined schedule: none."""


def config(data: dict) -> dict:
    """A ``config.json`` object with today's keys.

    One written before the single reward policy (no ``rl.reward_clip``) is
    read as it ran: no clip, and the task's reward offset for contrastive
    critics only (0 for the others), where it gave none.

    Args:
        data: the JSON object of a ``config.json`` (not changed).

    Returns:
        A copy of ``data``, upgraded; ``data`` itself where nothing changes.
    """
    rl = data.get("rl")
    if not isinstance(rl, dict) or "reward_clip" in rl:
        return data
    rl = {**rl, "reward_clip": False}
    if rl.get("reward_offset") is None:
        from bdlab.tasks import TASKS

        task = TASKS.get(data.get("task"))
        contrastive = data.get("algo") in CONTRASTIVE_BEFORE_REWARD_CLIP
        rl["reward_offset"] = task.reward_offset if task and contrastive else 0.0
    return {**data, "rl": rl}


def metrics_row(row: dict, errors: bool = True) -> dict:
    """A ``metrics.csv`` row with today's columns, in today's order.

    A row written before the conditioned actor's columns existed gets them
    appended (no candidates, new cells or improvements: 0), and, with
    ``errors``, the descriptor errors (NaN: no offspring had a target).

    Args:
        row: one row, column -> value (not changed).
        errors: False leaves the descriptor errors absent, so that a report
            can tell "not recorded" from "no offspring had a target" (NaN).

    Returns:
        A new dict: ``row``'s columns, then the missing ones.
    """
    row = dict(row)
    for column in CONDITIONED_COLUMNS:
        row.setdefault(column, 0)
    for column in DESCRIPTOR_ERROR_COLUMNS if errors else ():
        row.setdefault(column, float("nan"))
    return row


def checkpoint_state(state: dict, run_manifest: dict | None = None) -> dict:
    """A checkpoint's state (:func:`bdlab.checkpoint.load`) as today's
    :meth:`bdlab.runner.Runner.state_dict` writes it.

    Its metrics rows get today's columns (:func:`metrics_row`); one written
    before the pipelined schedule gets its ``pipeline`` (nothing trained
    ahead); one written before checkpoints carried their CPU seconds gets
    ``cpu_s`` from the manifest where the run stopped cleanly (status
    "interrupted": only then did an older bdlab write them down), else None
    (unknown).

    Args:
        state: the state as loaded (not changed).
        run_manifest: the run's manifest.json, for an old state's CPU seconds.

    Returns:
        A shallow copy of ``state``, upgraded.
    """
    state = dict(state)
    state["rows"] = [metrics_row(row) for row in state["rows"]]
    if "pipeline" not in state:
        state["pipeline"] = {"trained_for": 0, "learning": dict(NO_LEARNING)}
    if "cpu_s" not in state:
        run_manifest = run_manifest or {}
        stopped = run_manifest.get("status") == "interrupted"
        state["cpu_s"] = run_manifest.get("cpu_s") if stopped else None
    return state


def manifest(run_manifest: dict) -> dict:
    """A run's ``manifest.json`` object with its ``cpu_s`` None where it is
    known to be short, and a ``calibration`` (None where it predates the
    host calibration: its host's speed was not measured).

    Since checkpoints carry the CPU spent to reach them, each resume records
    it as ``cpu_s_before`` (None: unknown, and so is the total). A resume by
    an older bdlab lacks that key: it counted the sessions before only when
    they stopped cleanly (previous status "interrupted"); after a kill or a
    failure it started again from 0.

    Args:
        run_manifest: the JSON object of a run's manifest.json (not changed).

    Returns:
        A deep copy of ``run_manifest``, upgraded.
    """
    run_manifest = copy.deepcopy(run_manifest)
    for record in run_manifest.get("resumed") or []:
        if "cpu_s_before" in record:
            lost = record["cpu_s_before"] is None
        else:
            lost = record.get("previous_status") != "interrupted"
        if lost:
            run_manifest["cpu_s"] = None
    run_manifest.setdefault("calibration", None)
    return run_manifest


def headline(head: dict) -> dict:
    """A report's ``headline.json`` object with each task's arms as a list in
    their order (a report written before arms kept their order held a dict
    arm name -> numbers).

    Args:
        head: task -> arms, as read (not changed).

    Returns:
        task -> list of ``{"arm": name, **numbers}``.
    """
    return {
        task: [{"arm": k, **v} for k, v in arms.items()]
        if isinstance(arms, dict)
        else arms
        for task, arms in head.items()
    }
