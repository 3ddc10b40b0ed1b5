"""Every place where the algorithms differ is marked ``# SWITCH(<setting>)``.

The switches are derived from :data:`bdlab.config.ALGORITHM_SPECS`: every
:class:`~bdlab.config.AlgorithmSpec` attribute on which two named algorithms
differ. Each switch has one name, the setting that turns it: the run config
field that overrides the spec's value where there is one
(:data:`OVERRIDDEN_BY`; None there means "the algorithm's"), otherwise the
spec attribute itself (set by ``algo`` alone). Each switch's marker must be in
``src/bdlab``, every line of the algorithm's modules that reads a switch must
carry its marker, and every marker must name a real setting.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from bdlab.config import ALGORITHM_SPECS, AlgorithmSpec, RunConfig, make_config

SRC = Path(__file__).resolve().parents[1] / "src" / "bdlab"
SOURCES = {path: path.read_text() for path in sorted(SRC.rglob("*.py"))}

# The modules one generation runs through: where the algorithms differ.
ALGORITHM_MODULES = ("algorithms.py", "critic.py", "greedy.py", "variation.py")

# AlgorithmSpec attributes that a run config setting overrides.
OVERRIDDEN_BY = {"actor": "greedy_kind", "negatives": "rl.negatives"}

# What reads a switch besides ``spec.<attribute>``: the config's resolving
# methods, and ActorCritic's own copies of the critic's settings.
READS = {
    r"\.actor_kind\(\)": "greedy_kind",
    r"\.critic_negatives\(\)": "rl.negatives",
    r"\.actor_rollouts\(\)": "actor_rollouts",
    r"\bself\.mode\s*==": "critic",
    r"\bself\.negatives\s*==": "rl.negatives",
    r"\.schedule\s*==": "schedule",
    r"\.operator\s*==": "variation.operator",
    r"\.line_per_tensor\b": "variation.line_per_tensor",
}

MARKER = re.compile(r"SWITCH\(([^)]*)\)")


def _settings() -> set[str]:
    """Every run config field; those of the nested configs dotted (``rl.tau``)."""
    config = make_config("smoke")
    names = set()
    for f in dataclasses.fields(RunConfig):
        names.add(f.name)
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            names |= {f"{f.name}.{g.name}" for g in dataclasses.fields(value)}
    return names


def _switches() -> dict[str, str]:
    """Spec attribute -> its setting, for each attribute two algorithms differ in."""
    specs = list(ALGORITHM_SPECS.values())
    return {
        f.name: OVERRIDDEN_BY.get(f.name, f.name)
        for f in dataclasses.fields(AlgorithmSpec)
        if len({getattr(spec, f.name) for spec in specs}) > 1
    }


def _markers() -> list[tuple[str, str]]:
    """(where, name) of every ``SWITCH(...)`` in src/bdlab."""
    found = []
    for path, text in SOURCES.items():
        for number, line in enumerate(text.splitlines(), 1):
            for name in MARKER.findall(line):
                found.append((f"{path.name}:{number}", name))
    return found


def test_the_switches_are_derived_from_the_specs():
    switches = _switches()
    # the thesis's own switch and its successors' are among them
    assert {"critic", "descriptor_aware", "actor", "negatives"} <= set(switches)
    assert switches["actor"] == "greedy_kind"
    assert switches["critic"] == "critic"


def test_each_override_is_a_field_that_defaults_to_the_algorithms_value():
    fields = {f.name for f in dataclasses.fields(AlgorithmSpec)}
    config = make_config("smoke")
    for attribute, setting in OVERRIDDEN_BY.items():
        assert attribute in fields, attribute
        assert setting in _settings(), setting
        holder, _, name = setting.rpartition(".")
        owner = getattr(config, holder) if holder else config
        assert getattr(owner, name) is None, f"{setting} must default to None"


@pytest.mark.parametrize(("attribute", "setting"), sorted(_switches().items()))
def test_every_switch_is_marked_in_the_source(attribute, setting):
    names = {name for _, name in _markers()}
    assert setting in names, (
        f"AlgorithmSpec.{attribute} differs between algorithms, but no line of "
        f"src/bdlab is marked '# SWITCH({setting})'"
    )


def test_every_marker_names_one_real_setting():
    """One name per switch: a setting of the run config, or a spec attribute
    that no setting overrides (the overridden ones go by their setting's name)."""
    spec_only = {f.name for f in dataclasses.fields(AlgorithmSpec)} - set(OVERRIDDEN_BY)
    valid = _settings() | spec_only
    markers = _markers()
    assert len(markers) > 20
    bad = [
        f"{where}: SWITCH({name})"
        for where, name in markers
        if name not in valid and name != "<setting>"  # the docs' placeholder
    ]
    assert not bad, f"markers that name no setting: {bad}"
    unnamed = [
        f"{path.name}:{number}"
        for path, text in SOURCES.items()
        for number, line in enumerate(text.splitlines(), 1)
        if re.search(r"SWITCH(?!\()", line)
    ]
    assert not unnamed, f"'SWITCH' without '(<setting>)': {unnamed}"


def test_every_read_of_a_switch_is_marked():
    """In the modules a generation runs through, a line that reads a switch
    (``spec.<attribute>``, ``config.actor_kind()``, ...) carries its marker,
    on the line itself or the one above or below."""
    reads = {rf"\bspec\.{a}\b": s for a, s in _switches().items()} | READS
    unmarked, checked = [], 0
    for module in ALGORITHM_MODULES:
        lines = (SRC / module).read_text().splitlines()
        for i, line in enumerate(lines):
            code = line.split("#")[0]
            for pattern, setting in reads.items():
                if not re.search(pattern, code):
                    continue
                checked += 1
                near = "\n".join(lines[max(i - 1, 0) : i + 2])
                if f"SWITCH({setting})" not in near:
                    unmarked.append(f"{module}:{i + 1}: {line.strip()} ({setting})")
    assert checked > 15, "the reads of the switches were not found"
    assert not unmarked, "reads of a switch without its marker:\n" + "\n".join(unmarked)
