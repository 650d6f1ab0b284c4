"""Calibrate the twin against the real M0609 arm and print docs/twin.md (markdown) to stdout.

Usage: .venv/bin/python benchmarks/calibrate_twin.py [--minutes 5] > docs/twin.md

Simulates twin units with the M0609 URDF of ../shared/datasets/doosan_m0609_sample (rotor inertia
from pipelines.dynamics) and with the UR5 default, decimates the 1 kHz recordings to 100 Hz like the
real logs, and runs ../shared/tools/twin_vs_real.py on them (k0 = 20 /s). Also prints the collision
statistics and the unit-to-unit statistic. Needs the shared folder ($FLEET_SHARED or ../shared).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipelines.data.recording import Recording, write_recording
from pipelines.evaluate.events import runs_of
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.sim import Session, TwinConfig, simulate, twin_config
from pipelines.sim.runner import shared_folder
from pipelines.sim.statistics import unit_to_unit_ratio
from pipelines.train.mob_fit import fit_mob

ROWS = (
    "pos err mrad",
    "vel err mrad/s",
    "coulomb Nm",
    "viscous Nm s/rad",
    "resid std raw Nm",
    "resid std fit Nm",
    "p95 coll/free Nm",
)
LABELS = {
    "pos err mrad": "mean tracking error \\|q_d − q\\| (mrad)",
    "vel err mrad/s": "mean velocity error \\|q̇_d − q̇\\| (mrad/s)",
    "coulomb Nm": "Coulomb friction seen in the residual (Nm)",
    "viscous Nm s/rad": "viscous friction (Nm·s/rad)",
    "resid std raw Nm": "free-motion residual std, raw (Nm)",
    "resid std fit Nm": "… after a Coulomb + viscous fit (Nm)",
    "p95 coll/free Nm": "p95 \\|residual − friction fit\\| in collisions vs free (Nm)",
}


def load_tool():
    path = shared_folder() / "tools/twin_vs_real.py"
    if not path.is_file():
        raise SystemExit(f"needs {path} (set FLEET_SHARED)")
    spec = importlib.util.spec_from_file_location("twin_vs_real", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, path


def decimated(rec: Recording, every: int = 10) -> Recording:
    """Return every 10th sample as a 100 Hz recording (the real logs' rate)."""
    idx = np.arange(0, len(rec), every)
    header = rec.header.model_copy(update={"rate_hz": rec.header.rate_hz / every})
    return Recording(
        header,
        rec.t[idx],
        {k: v[idx] for k, v in rec.signals.items()},
        rec.collision[idx],
        rec.segment_start[idx],
        {},
    )


def simulate_unit(
    config: TwinConfig, serial: str, minutes: float, folder: Path
) -> tuple[list[Path], list, float]:
    """Free motion + collision session (no tool) of one unit: 100 Hz files, 1 kHz recordings, µs per step."""
    paths, recs, elapsed = [], [], 0.0
    for scenario in ("free_motion", "collision_session"):
        start = time.perf_counter()
        rec = simulate(config, Session(serial, 1, scenario, 0.0, minutes * 60.0, session="calibration"))
        elapsed += time.perf_counter() - start
        recs.append(rec)
        paths.append(write_recording(decimated(rec), folder / f"{serial}_{scenario}.parquet"))
    return paths, recs, elapsed / sum(len(r) for r in recs) * 1e6


def twin_figures(tool, free: Path, collision: Path) -> dict[str, list[str]]:
    """twin_vs_real figures: all rows from the free-motion file, the p95 row from the collision file."""
    free_stats, _, _ = tool.stats(str(free))
    coll_stats, _, _ = tool.stats(str(collision))
    out = {k: [f"{x:.2f}" if k != "vel err mrad/s" else f"{x:.2f}" for x in free_stats[k]] for k in ROWS[:-1]}
    out["p95 coll/free Nm"] = coll_stats["p95 coll/free Nm"]
    return out


def figures_table(tool, units: dict[str, dict[str, list[str]]], real: bool) -> str:
    serials = list(units)
    lines = ["| quantity | unit | j1 | j2 | j3 | j4 | j5 | j6 |", "|---|---|---|---|---|---|---|---|"]
    for key in ROWS:
        for i, serial in enumerate(serials):
            lines.append(
                f"| {LABELS[key] if i == 0 else ''} | twin {serial} | "
                + " | ".join(units[serial][key])
                + " |"
            )
        if real:
            lines.append("| | **real M0609** | " + " | ".join(tool.REAL[key].split()) + " |")
    return "\n".join(lines)


def collision_section(recs: list[Recording]) -> str:
    onsets, durations, labelled, seconds, p95 = 0, [], 0, 0.0, []
    for rec in recs:
        edges = np.diff(np.concatenate([[0], rec.collision.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        onsets += len(starts)
        durations += list((ends - starts) / rec.header.rate_hz)
        labelled += int(rec.collision.sum())
        seconds += rec.duration_s
        ext = np.column_stack([rec.truth[f"truth_tau_ext_{j}"] for j in range(6)])
        p95.append(np.percentile(np.abs(ext[rec.collision]), 95, axis=0))
    share = labelled / (seconds * 1000.0)
    return "\n".join(
        [
            f"- {onsets} events in {seconds / 60:.0f} min: **{onsets / seconds * 300:.0f} per 5 min** "
            "(target about 60)",
            f"- label runs from **{min(durations) * 1e3:.0f} ms to {max(durations):.2f} s** (target "
            f"0.01–2 s; the paper: 0.01–2.04 s), median {np.median(durations):.2f} s",
            f"- {100 * share:.1f} % of collision-session samples labelled, i.e. "
            f"**{100 * share * 70 / 190:.1f} %** in the paper's training mix of 120 min free + 70 min "
            "collisions (target about 5 %)",
            "- p95 of the true \\|τ_ext\\| while labelled, per joint (Nm): "
            + " / ".join(f"{x:.0f}" for x in np.mean(p95, axis=0)),
        ]
    )


def event_peaks(free: Recording, collision: Recording, tolerance_samples: int = 0) -> tuple[np.ndarray, ...]:
    """Per collision event: peak |τ_MOB − friction fit| on joints 1–3 (Nm), ms to 5 σ (−1 never), length (s).

    The friction fit is the MOB + friction detector's (pipelines.models.mob) fitted on `free`; σ is the
    spread of its residual on `free`. `tolerance_samples` opens each window early (real labels lead).
    """
    detector = MOBFrictionDetector(MOBConfig(policy="ksigma"))
    fit_mob(detector, [free])
    excess = np.abs(detector.external_torque(collision))[:, :3]
    sigma = np.abs(detector.external_torque(free))[:, :3].std(axis=0)
    runs = runs_of(collision.collision, collision.segment_start)
    peaks, to_5sigma, lengths = [], [], []
    for start, stop in zip(runs.start, runs.stop, strict=True):
        peaks.append(excess[max(0, start - tolerance_samples): stop + 5].max())
        above = np.flatnonzero((excess[start: stop + 5] / sigma).max(axis=1) > 5.0)
        to_5sigma.append(above[0] * 1e3 / collision.header.rate_hz if len(above) else -1.0)
        lengths.append((stop - start) / collision.header.rate_hz)
    return np.array(peaks), np.array(to_5sigma), np.array(lengths)


def event_row(name: str, peaks: np.ndarray, to_5sigma: np.ndarray) -> str:
    """One markdown row: count, min and percentiles of the peaks, share below 15 Nm, median ms to 5 σ."""
    pct = " / ".join(f"{x:.0f}" for x in np.percentile(peaks, [10, 25, 50, 75]))
    seen = to_5sigma[to_5sigma >= 0]
    median_ms = f"{np.median(seen):.0f}" if len(seen) else "–"
    return (f"| {name} | {len(peaks)} | {peaks.min():.0f} | {pct} | {100 * np.mean(peaks < 15):.0f} % | "
            f"{100 * np.mean(to_5sigma < 0):.0f} % | {median_ms} |")


def event_section(real: tuple[Recording, Recording] | None, twins: dict[str, list[tuple[Recording, ...]]]) -> str:
    """Markdown table of per-event collision strength: the real sample beside twin pushes and impacts."""
    lines = ["| recordings | events | min | p10 / p25 / p50 / p75 | below 15 Nm | never 5 σ | median ms to 5 σ |",
             "|---|---|---|---|---|---|---|"]
    if real is not None:
        peaks, to_5sigma, _ = event_peaks(*real, tolerance_samples=20)
        lines.append(event_row("**real M0609** (all pushes, 0.47–0.73 s)", peaks, to_5sigma))
    for robot, pairs in twins.items():
        parts = [event_peaks(free, coll) for free, coll in pairs]
        peaks, to_5sigma, lengths = (np.concatenate(x) for x in zip(*parts, strict=True))
        impact = lengths <= 0.06
        lines.append(event_row(f"twin {robot} pushes", peaks[~impact], to_5sigma[~impact]))
        lines.append(event_row(f"twin {robot} impacts (≤ 60 ms)", peaks[impact], to_5sigma[impact]))
    return "\n".join(lines)


def real_sample(folder: Path) -> tuple[Recording, Recording] | None:
    """Import the shared M0609 logs (free, collision) with the project's importer; None when absent."""
    from real_m0609 import import_both, sample_dir

    sample = sample_dir()
    if sample is None:
        return None
    recs, _, _ = import_both(sample, folder)
    return recs["random_free_log7"], recs["random_collision_log4"]


def unit_statistic(config: TwinConfig, minutes: float) -> str:
    def run(serial: str, session: str, program: str | None):
        return simulate(
            config, Session(serial, 1, "free_motion", 2.0, minutes * 60.0, session=session, program=program)
        )

    lines = ["| comparison | between units | between two sessions of one unit | ratio |", "|---|---|---|---|"]
    for label, program in (
        ("same station program (EOL)", "eol"),
        ("each session its own random moves", None),
    ):
        a1, a2, b, c = (
            run("U-A", "day-1", program),
            run("U-A", "day-2", program),
            run("U-B", "day-1", program),
            run("U-C", "day-1", program),
        )
        between, within, ratio = unit_to_unit_ratio([(a1, a2)], [(a1, b), (a1, c), (b, c)])
        lines.append(f"| {label} | {between:.3f} | {within:.3f} | **{ratio:.1f}** |")
    return "\n".join(lines)


def git_head() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def parameter_table(configs: dict[str, TwinConfig]) -> str:
    lines = ["| parameter | " + " | ".join(configs) + " |", "|---|" + "---|" * len(configs)]

    def row(name: str, get) -> None:
        lines.append(f"| {name} | " + " | ".join(get(c) for c in configs.values()) + " |")

    def six(values) -> str:
        return " / ".join(f"{v:g}" for v in values)

    row("Coulomb F_c, median unit (Nm)", lambda c: six(c.friction.coulomb_nm))
    row("viscous F_v, median unit (Nm·s/rad)", lambda c: six(c.friction.viscous_nms))
    row(
        "F_s / F_c, Stribeck v_s (rad/s), ε (rad/s)",
        lambda c: (
            f"{c.friction.static_over_coulomb:g}, "
            f"{c.friction.stribeck_velocity_rad_s:g}, {c.friction.smoothing_velocity_rad_s:g}"
        ),
    )
    row(
        "load dependence (Nm per Nm), ripple low/high",
        lambda c: (
            f"{c.friction.load_coefficient:g}, "
            f"{c.friction.ripple_low_amplitude:g}/{c.friction.ripple_high_amplitude:g}"
        ),
    )
    row(
        "cold excess Coulomb/viscous, warm-up τ (s), start warmth",
        lambda c: (
            f"{c.friction.cold_coulomb_excess:g}/{c.friction.cold_viscous_excess:g}, "
            f"{c.friction.warmup_time_constant_s:g}, {c.friction.start_warmth}"
        ),
    )
    row(
        "unit spread σ: F_c, F_v, masses ±, k_t ±, com (mm)",
        lambda c: (
            f"{c.spread.coulomb_rel:g}, "
            f"{c.spread.viscous_rel:g}, {c.spread.link_mass_rel:g}, {c.spread.torque_constant_rel:g}, "
            f"{1e3 * c.spread.com_offset_m:g}"
        ),
    )
    row("rotor inertia (kg·m²)", lambda c: six(c.robot.rotor_inertia_kgm2))
    row("torque limits (Nm)", lambda c: six(c.robot.torque_limits_nm) if c.robot.torque_limits_nm else "URDF")
    row("Kp (Nm/rad)", lambda c: six(c.controller.kp_nm_rad))
    row("Kd (Nm·s/rad)", lambda c: six(c.controller.kd_nms_rad))
    row(
        "encoder counts/rev, velocity filter (Hz)",
        lambda c: f"{c.sensors.encoder_counts_per_rev:g}, {c.controller.velocity_cutoff_hz:g}",
    )
    row(
        "push / impact force (N), horizontal share",
        lambda c: (
            f"{c.collisions.push_force_n} / "
            f"{c.collisions.impact_force_n}, {c.collisions.horizontal_fraction:g}"
        ),
    )
    row(
        "push rise (s), minimum lever (Nm per N)",
        lambda c: f"{c.collisions.push_rise_s}, {c.collisions.min_lever_m:g}",
    )
    row("config sha256", lambda c: f"`{c.sha256()[:12]}`")
    return "\n".join(lines)


TEMPLATE = """# The digital twin: calibration against the real M0609 and unit-to-unit spread

Generated at commit `{commit}` by

    {command}

({minutes:g} min per scenario and unit; twin config hashes below). Do not edit by hand: change
`pipelines/sim/config.py` or the script and regenerate.
The real figures come from `../shared/datasets/doosan_m0609_sample` (two 100 Hz logs, 40 s free and
82 s with 18 collisions) as printed by `../shared/tools/twin_vs_real.py`; the twin's come from the
same tool run on 100 Hz copies of 1 kHz twin recordings (observer gain k0 = 20 /s, nominal model =
URDF + rotor inertia, no tool), so both go through identical code.

## What is simulated

Per unit (drawn from robot, serial and fleet seed with sha256 → numpy SeedSequence): link masses
±3 %, centre-of-mass offsets of millimetres, rotor inertia ±3 %, torque constants ±3 %, and per-joint
friction — Coulomb, static (Stribeck), viscous, load dependence, two-harmonic position ripple and a
warm-up drift over the hour. The controller runs at 1 kHz: encoder quantization, a filtered
difference for q̇, PD + nominal-model RNEA feed-forward, torque limits, current-loop and
current-sensor noise, ADC quantization; τ_m = nominal k_t × measured current. Physics: pinocchio
ABA on the unit's true model, semi-implicit in the friction (dt·∂f/∂q̇ added to the armature).
τ_MOB is the unit's own momentum observer on the nominal model. Collisions: forces on links 2–6
(impacts of 10–50 ms to pushes of 2 s), τ_ext = Jᵀ F, label = force above 5 N.

## Parameters

{params}

## Calibration: twin M0609 units beside the real arm

{m0609}

`twin_vs_real.py` verbatim on unit M-1 (free motion, then the collision session):

```
{verbatim}
```

## The UR5 default, same tool (real M0609 figures for the order of magnitude)

{ur5}

## Collisions

Per event: the peak of \\|τ_MOB − friction fit\\| on joints 1–3 (Nm), the friction fit and its σ being
the MOB + friction detector's fitted on the same unit's free motion, all at 100 Hz; "never 5 σ"
counts events whose excess never passes 5 σ of the free-motion residual on any of joints 1–3. The
real sample's windows open 200 ms early because its switch labels lead the torque.

{events}

M0609 twin, {minutes:g} min collision session per unit:

{collisions_m0609}

UR5 twin:

{collisions_ur5}

## Unit-to-unit difference

The friction seen in the free-motion residual (Coulomb + viscous + offset fit of τ_MOB, per joint)
compared as the relative RMS difference of the fitted curves (`pipelines.sim.statistics`), UR5,
2 kg tool, {unit_minutes:g} min sessions; three units, and two sessions of unit U-A on different
days (other start warmth, other noise):

{unit}

## Speed

Median over the calibration runs above: {speed:.1f} µs per simulated 1 kHz step including the
observer and writing nothing ({rt:.0f}× real time per core; budget ≥ 50×), with a load average of
{load:.1f} on {cpus} CPUs when it finished (other work on the machine slows it:
`benchmarks/bench_sim.py` on a quiet machine breaks it down; see docs/benchmarks.md).

## Where the twin still differs, and why

{differences}

## Regenerate

```
{command}
```
"""

DIFFERENCES = """\
Written for the M0609 config `{m0609_sha}` and the UR5 config `{ur5_sha}`; re-read it after re-tuning.

- **Velocity errors are lower than the real arm's** on joints 1–4 (about 0.9–1.5 against
  1.4–2.1 mrad/s): the twin's q̇ is a clean filtered encoder difference of a rigid arm, the real
  one comes through joint elasticity, gear backlash and the vendor's estimator, none of which is
  modelled. Position errors land in the real ranges on joints 1–3 with the M0609 preset's gains
  (chosen for that; the real controller's gains and friction compensation are unknown) and at or a
  little above them on the wrist.
- **The mean position error matches for the wrong reason.** On the real arm, this sample and the
  5 kg tool logs alike, q_d − q is a pure 5.4–5.7 ms delay times q̇_d, with about 0.1–0.3 mrad left
  over in free motion and under 1 mrad under a push: a stiff drive that follows its logged reference
  late. The preset has no such delay. Its soft PD loop makes the same mean error out of compliance,
  so under a contact the twin arm yields far more: 4.8–6.2 mrad (p95, after the fitted delay, in
  the sim-to-real twin sessions) where the real arm yields 0.2–1.0, and its tracking errors jump
  where the real arm's hardly move. `controller.reference_lag_s` (off by default) and stiffer
  gains reproduce the real drive; `pipelines/sim/fleets/sim_to_real_calibrated.toml` sets them, and
  docs/real_transfer.md measures both sides and what it changes for transfer to the real arm. The
  preset itself is unchanged, because every M0609 result on the twin was made with it.
- **Friction seen in the residual** is centred on the real arm's figures (the median unit was set
  to them) and spread by σ = 0.25 per unit and parameter, so single twin units scatter by tens of
  percent around the real values (M-1 and M-3 happen to draw joint-6 viscous friction about 3σ
  high). The spread is a choice, not a measurement: the sample is one arm. The real joint-2 viscous
  value moved from 19 to 30 Nm·s/rad between two logs; the twin's warm-up drift (+25 % viscous when
  cold, start warmth uniform in 0.3–1) covers part of such within-unit change.
- **Residual spread after the friction fit is lower than the real arm's on joint 2** (about 2.5–4
  against 4.0–5.6 Nm) and at the low end on joint 1: it comes from the unit's mass, centre-of-mass
  and k_t errors, ripple, Stribeck and load dependence, while the real arm adds effects the twin
  lacks (elasticity, cable forces, gravity-dependent friction beyond a linear load term).
- **Collisions**: strength and direction are a designed mixture (M0609: 60–180 N pushes rising in
  20–80 ms, 150–500 N impacts; UR5: 45–150 N and 100–350 N; 85 % of pushes from a horizontal
  direction, links 2–6 equally likely, a contact that moves no joint by at least 0.15 Nm per N drawn
  again) calibrated on the per-event table above: the twin M0609's pushes have the real sample's
  per-event peaks (the real 18 are all pushes; the twin's p10 is a little lower, its median a
  little higher). The p95 residual over all collision samples is now above the real arm's on
  joints 2–3 (about 80–100 and 50–60 against 63 and 31 Nm), because the twin's long strong pushes
  dominate that figure; the per-event peaks decide detection, so they were the target. Before
  this calibration (commit `65c00da`: 35–220 N pushes with fixed 150 ms ramps, 60–400 N impacts,
  no lever check) the same per-event code gave p10/p50 of 10/27 Nm
  on a 3-min twin M0609 session against the real 28/41 Nm, 22 % of events below 15 Nm against the
  real 6 %, and 6 % never above 5 σ: a share of contacts ran along the joint axes (on the upper arm
  next to the shoulder, 0.06 m median lever) and no joint-torque detector could see them. Joint 4
  sees less than the real arm and joints 5–6 more, because the twin hits the short wrist links as
  often as the long ones. The sample has only 18 collisions, so it is a coarse target; the twin's
  sessions also hold 10–50 ms impacts that the 20 /s observer attenuates, which the sample lacks.
- **UR5**: no real UR5 data here. Its friction is the M0609's scaled to its smaller drives and its
  gains are softer, so its tracking errors fall in the paper's range (about 2–4 mrad, 2–3.5 mrad/s;
  the paper reports 1.4–3.5 mrad and 2.9–5.1 mrad/s), not in the M0609 sample's.
- The real logs are 100 Hz and their observer ran at 100 Hz; the twin's observer runs at 1 kHz and
  is decimated afterwards (slightly less discretization lag).
"""


def render(sections: dict[str, str], minutes: float, speed_us: float, shas: dict[str, str]) -> str:
    """Fill the markdown template with the measured sections."""
    command = "python benchmarks/calibrate_twin.py" + ("" if minutes == 5.0 else f" --minutes {minutes:g}")
    return TEMPLATE.format(
        command=f".venv/bin/{command} > docs/twin.md",
        commit=git_head(),
        minutes=minutes,
        unit_minutes=min(minutes, 2.0),
        speed=speed_us,
        rt=1e3 / speed_us,
        load=os.getloadavg()[0],
        cpus=os.cpu_count(),
        differences=DIFFERENCES.strip().format(**shas),
        **sections,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=5.0, help="minutes per scenario and unit")
    args = parser.parse_args()
    tool, tool_path = load_tool()
    urdf = shared_folder() / "datasets/doosan_m0609_sample/m0609.urdf"
    configs = {"m0609": twin_config("m0609", urdf), "ur5": twin_config("ur5")}
    speeds: list[float] = []
    sections: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        figures, recs, pairs, verbatim = {}, {}, {}, ""
        for robot, serials in (("m0609", ("M-1", "M-2", "M-3")), ("ur5", ("U-1", "U-2"))):
            figures[robot], recs[robot], pairs[robot] = {}, [], []
            for serial in serials:
                paths, made, us_per_step = simulate_unit(configs[robot], serial, args.minutes, Path(tmp))
                speeds.append(us_per_step)
                figures[robot][serial] = twin_figures(tool, *paths)
                recs[robot] += [made[1]]
                pairs[robot].append((decimated(made[0]), decimated(made[1])))
                if serial == "M-1":
                    verbatim = subprocess.run(
                        [sys.executable, str(tool_path), *map(str, paths)],
                        capture_output=True,
                        text=True,
                        check=True,
                    ).stdout
                    verbatim = verbatim.replace(tmp + "/", "")
        sections["m0609"] = figures_table(tool, figures["m0609"], real=True)
        sections["ur5"] = figures_table(tool, figures["ur5"], real=True)
        sections["verbatim"] = verbatim.strip()
        sections["events"] = event_section(real_sample(Path(tmp)), pairs)
    sections["collisions_m0609"] = collision_section(recs["m0609"])
    sections["collisions_ur5"] = collision_section(recs["ur5"])
    sections["unit"] = unit_statistic(configs["ur5"], min(args.minutes, 2.0))
    sections["params"] = parameter_table(configs)
    shas = {f"{name}_sha": config.sha256()[:12] for name, config in configs.items()}
    print(render(sections, args.minutes, float(np.median(speeds)), shas))


if __name__ == "__main__":
    main()
