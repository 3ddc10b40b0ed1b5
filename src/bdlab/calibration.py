"""How fast this host is: a short, fixed micro-benchmark for comparing CPU
seconds across hosts.

Each run records one at its start, one at each resume and one at its end
(manifest.json's ``calibration``, see docs/run-folder.md): hosts of one CPU
model differ in speed by up to about 2x for the same config, so a run's CPU
seconds say how much work it did only next to how fast its host was.

Two parts, the two kinds of work a run does, each timed as the median of
:data:`REPEATS` repeats:

- **simulator**: an ant (pybullet_data's ``mjcf/ant.xml``) on a plane, driven
  by fixed torques for :data:`SIM_STEPS` steps, in its own DIRECT client (no
  run's client is touched);
- **matmul**: :data:`MATMULS` products of two fixed float32
  ``MATMUL_SIZE x MATMUL_SIZE`` matrices on one torch thread (the thread
  count is restored after).

Both are timed on the calling thread's CPU clock (``time.thread_time``), not
the wall clock: on a busy host the wall clock counts the waits for a core,
which have nothing to do with the host's speed and which CPU seconds do not
count either. The data is fixed and made without any random generator, so no
run's RNG is consumed (tests/test_calibration.py checks that a run's results
are the same with and without it).

The combined :func:`calibrate` ``speed`` is the geometric mean over the parts
of :data:`REFERENCE` seconds / measured seconds: 1.0 on the reference host,
2.0 on a host twice as fast. ``cpu_s * speed`` is then a run's CPU seconds in
reference-host seconds (:func:`calibrated_cpu_s`).

The rest of the module reads the calibrations of finished runs for the
reports: each run's host (:func:`run_host`) and speed (:func:`host_speed`),
and which runs' CPU seconds may be put on one scale (:func:`comparable`).

This module imports no bdlab module but :mod:`bdlab.migrate`, and torch and
pybullet only inside the functions that measure.
"""

from __future__ import annotations

import math
import platform
import statistics
import time

from bdlab import migrate

SIM_STEPS = 1000
"""Simulator steps per repeat."""

MATMUL_SIZE = 256
"""Side of the square float32 matrices multiplied."""

MATMULS = 150
"""Matrix products per repeat."""

REPEATS = 5
"""Repeats of each part; a part's time is their median."""

REFERENCE = {"simulator_s": 0.093, "matmul_s": 0.0595}
"""Each part's seconds on the reference host (speed 1.0): the AMD EPYC
(AVX512) the calibration was written on, the medians of nine calibrations,
each in its own process, on 2026-12-25 (docs/reproducibility.md)."""


TOLERANCE = 0.25
"""How far apart two speeds may be and still count as one: the largest over
the smallest at most ``1 + TOLERANCE``. Ten calibrations of one host, each in
its own process, under heavy load (load average 8.7 on 2 cores) spread by
1.24x, a coefficient of variation of 7 % (docs/reproducibility.md); the hosts
the committed runs came from differ by up to about 2x."""


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``; else ``platform.processor()``)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    return platform.processor() or None


def _ant_world():
    """``(client, ant, joints)``: a new DIRECT pybullet client holding a plane
    and an ant whose revolute joints take torques (their default velocity
    motors off)."""
    import pybullet as p
    import pybullet_data

    client = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    p.setGravity(0, 0, -9.8, physicsClientId=client)
    p.loadURDF("plane.urdf", physicsClientId=client)
    ant = p.loadMJCF("mjcf/ant.xml", physicsClientId=client)[0]
    joints = [
        j
        for j in range(p.getNumJoints(ant, physicsClientId=client))
        if p.getJointInfo(ant, j, physicsClientId=client)[2] == p.JOINT_REVOLUTE
    ]
    p.setJointMotorControlArray(
        ant, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints),
        physicsClientId=client,
    )  # fmt: skip
    return client, ant, joints


def _simulator_s() -> float:
    """Thread CPU seconds of :data:`SIM_STEPS` steps of a fresh ant world
    (its own DIRECT client, disconnected after)."""
    import pybullet as p

    client, ant, joints = _ant_world()
    try:
        torques = [
            [20.0 * math.sin(0.05 * i + k) for k in range(len(joints))]
            for i in range(SIM_STEPS)
        ]
        start = time.thread_time()
        for forces in torques:
            p.setJointMotorControlArray(
                ant, joints, p.TORQUE_CONTROL, forces=forces, physicsClientId=client
            )
            p.stepSimulation(physicsClientId=client)
        return time.thread_time() - start
    finally:
        p.disconnect(physicsClientId=client)


def _matrices():
    """Two fixed float32 ``(MATMUL_SIZE, MATMUL_SIZE)`` tensors with entries
    in [-1, 1), made without any random generator."""
    import torch

    n = MATMUL_SIZE
    i = torch.arange(n * n, dtype=torch.float64).reshape(n, n)
    a = torch.sin(0.37 * i).to(torch.float32)
    b = torch.cos(0.61 * i).to(torch.float32)
    return a, b


def _matmul_s(a, b) -> float:
    """Thread CPU seconds of :data:`MATMULS` products ``a @ b`` on one torch
    thread; torch's thread count is restored after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        start = time.thread_time()
        for _ in range(MATMULS):
            torch.mm(a, b)
        return time.thread_time() - start
    finally:
        torch.set_num_threads(threads)


def speed(parts: dict) -> float | None:
    """The geometric mean over the parts of :data:`REFERENCE` seconds /
    measured seconds (None where a part is missing or not positive)."""
    ratios = []
    for key, reference in REFERENCE.items():
        measured = parts.get(key)
        if not measured or measured <= 0 or reference <= 0:
            return None
        ratios.append(reference / measured)
    return math.exp(sum(math.log(r) for r in ratios) / len(ratios))


def calibrate() -> dict:
    """Measure this host's speed (about a second of CPU).

    Consumes no random generator and leaves torch's thread count as it was.

    Returns:
        ``{"simulator_s", "matmul_s", "speed", "cpu_model", "torch_threads"}``:
        each part's median thread CPU seconds over :data:`REPEATS` repeats,
        the combined :func:`speed` (1.0: the reference host), the CPU model
        and the torch threads the matmul part used (1).
    """
    a, b = _matrices()
    parts = {
        "simulator_s": statistics.median(_simulator_s() for _ in range(REPEATS)),
        "matmul_s": statistics.median(_matmul_s(a, b) for _ in range(REPEATS)),
    }
    parts = {k: round(v, 6) for k, v in parts.items()}
    fast = speed(parts)
    return {
        **parts,
        "speed": None if fast is None else round(fast, 4),
        "cpu_model": cpu_model(),
        "torch_threads": 1,
    }


def calibrated_cpu_s(cpu_s: float, speed: float) -> float:
    """CPU seconds on a host of relative ``speed``, in reference-host seconds
    (``cpu_s * speed``: a host twice as fast does the same work in half the
    seconds)."""
    return cpu_s * speed


def machine_names(run_manifest: dict) -> list[str]:
    """The machine types (CPU model, torch's CPU capability) a run computed
    on: where it started and where each resume went on, each once; "unknown"
    where its manifest predates the record."""
    names = []
    for r in [run_manifest, *(run_manifest.get("resumed") or [])]:
        if r.get("cpu_model") is None and r.get("torch_cpu_capability") is None:
            name = "unknown"
        else:
            name = (
                f"{r.get('cpu_model') or '?'} ({r.get('torch_cpu_capability') or '?'})"
            )
        if name not in names:
            names.append(name)
    return names


def run_host(run_manifest: dict) -> str:
    """The host a run computed on, as its manifest names it: the machine type
    (CPU model and torch's CPU capability) where it started and where each
    resume went on (joined by " then "), and the platform string of its start
    (which tells apart hosts of one CPU model: kernel builds differ); "unknown"
    where the manifest predates the record of the machine."""
    host = " then ".join(machine_names(run_manifest))
    if run_manifest.get("platform"):
        host += f", {run_manifest['platform']}"
    return host


def host_speed(run_manifest: dict) -> dict:
    """What a run's calibrations say about its host's speed.

    Args:
        run_manifest: the JSON object of its manifest.json (read through
            :func:`bdlab.migrate.manifest`: an old one has None).

    Returns:
        ``{"speed", "spread", "whole"}``: the median of its calibrations'
        speeds (None: none recorded), their largest over their smallest
        (None: none), and whether they cover the whole run (the first at its
        start, the last at its end).
    """
    records = migrate.manifest(run_manifest)["calibration"] or []
    speeds = [r["speed"] for r in records if r.get("speed")]
    if not speeds:
        return {"speed": None, "spread": None, "whole": False}
    moments = [r.get("moment") for r in records]
    return {
        "speed": statistics.median(speeds),
        "spread": max(speeds) / min(speeds),
        "whole": moments[0] == "start" and moments[-1] == "end",
    }


def comparable(speeds: dict, tolerance: float = TOLERANCE) -> dict:
    """Which runs' CPU seconds may be put on one scale: those whose host
    speeds agree.

    A run qualifies with a calibration at its start and at its end that agree
    within ``tolerance`` (its host's speed held during the run); of those, the
    largest group whose speeds lie within a factor ``1 + tolerance`` of each
    other is comparable (of equal groups, the slower).

    Args:
        speeds: run key -> :func:`host_speed`.
        tolerance: as :data:`TOLERANCE`.

    Returns:
        run key -> None (comparable), or why not, in words.
    """
    why = {}
    steady = []
    for key, s in speeds.items():
        if s["speed"] is None:
            why[key] = PREDATES
        elif not s["whole"]:
            why[key] = "its calibrations do not cover the whole run"
        elif s["spread"] > 1 + tolerance:
            why[key] = (
                f"its host's speed changed during the run (by {s['spread'] - 1:.0%})"
            )
        else:
            steady.append(key)
    ranked = sorted(steady, key=lambda k: speeds[k]["speed"])
    group = []
    for i, low in enumerate(ranked):
        top = speeds[low]["speed"] * (1 + tolerance)
        window = [k for k in ranked[i:] if speeds[k]["speed"] <= top]
        if len(window) > len(group):
            group = window
    if group:
        low, high = speeds[group[0]]["speed"], speeds[group[-1]]["speed"]
    for key in steady:
        why[key] = None
        if key not in group:
            why[key] = (
                f"host speed {speeds[key]['speed']:.2f}, outside the comparable "
                f"runs' {low:.2f}-{high:.2f}"
            )
    return {key: why[key] for key in speeds}


def compare_runs(manifests: dict) -> dict:
    """Each run's host, CPU seconds and host speed, and whether its CPU
    seconds go on the calibrated scale.

    Args:
        manifests: run key -> the JSON object of its manifest.json; the runs
            one comparison covers (one task's).

    Returns:
        run key -> ``{"host", "cpu_s", "speed", "calibrated_cpu_s",
        "why_not"}``: :func:`run_host`, the run's CPU seconds (None: not
        recorded), its host speed (None: no calibration), its
        :func:`calibrated_cpu_s` where it is comparable (else None), and None
        where it is comparable, else why not in words (:func:`comparable`).
    """
    speeds = {key: host_speed(m) for key, m in manifests.items()}
    verdicts = comparable(speeds)
    out = {}
    for key, m in manifests.items():
        cpu = migrate.manifest(m).get("cpu_s")
        why = verdicts[key]
        if why is None and cpu is None:
            why = "no CPU seconds recorded"
        speed_ = speeds[key]["speed"]
        out[key] = {
            "host": run_host(m),
            "cpu_s": None if cpu is None else float(cpu),
            "speed": speed_,
            "calibrated_cpu_s": None if why else calibrated_cpu_s(float(cpu), speed_),
            "why_not": why,
        }
    return out


PREDATES = "no host calibration (the run predates it)"
"""Why a run without a calibration is not on the calibrated scale."""
