"""Real inputs for report tests: three twin units through real fine-tune jobs, verdicts as the station writes them.

- TGT-3: the shared target upload, lenient gates: accepted, healthy.
- TGT-4: another unit, a false-alarm gate of 10 /h that one minute of holdout cannot prove: rejected.
- TGT-9: a unit whose joint 3 drags (Coulomb friction x3, a fault injected into the twin's unit draw):
  accepted, with a health flag.
Unit health comes from friction identified on twin recordings (the MOB + friction model's fit) and a
robust z-score against the other recordings, standing in for pipelines.acceptance.health.
"""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

LENIENT = """schema_version = 1
name = "test-lenient"
robot_model = "ur5"
[detection]
df_rate_upper95_max = 1.0
dd_mean_ms_max = 10000
dd_p95_ms_max = 10000
[false_positives]
fpn_per_hour_upper95_max_cf = {fpn}
[evidence]
min_collisions = 1
min_free_motion_minutes = 0.5
"""
DEFECT_JOINT, DEFECT_FACTOR = 2, 3.0  # joint 3 (index 2) drags
T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def _simulate_unit(root: Path, serial: str, defect: bool) -> list[Path]:
    """Two 75 s free-motion recordings of a twin unit (2 kg then 0 kg tool), optionally with a dragging joint."""
    import pipelines.sim.runner as runner
    from pipelines.data.recording import write_recording
    from pipelines.sim import Session, simulate, twin_config

    draw = runner.draw_unit

    def dragging(config, name, seed):
        unit = draw(config, name, seed)
        coulomb = unit.friction.coulomb_nm.copy()
        coulomb[DEFECT_JOINT] *= DEFECT_FACTOR
        static = np.maximum(unit.friction.static_nm, coulomb)
        return dataclasses.replace(unit, friction=dataclasses.replace(unit.friction, coulomb_nm=coulomb,
                                                                      static_nm=static))

    paths = []
    with pytest.MonkeyPatch.context() as mp:
        if defect:
            mp.setattr(runner, "draw_unit", dragging)
        for i, tool in enumerate((2.0, 0.0)):
            rec = simulate(twin_config("ur5"), Session(serial, 3, "free_motion", tool, 75, session=f"u{i}"))
            paths.append(write_recording(rec, root / f"{serial}_free_{tool:g}_u{i}.parquet"))
    return paths


def friction_figures(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coulomb (Nm), viscous (Nm·s/rad) and residual std (Nm) per joint, fitted on a recording's free motion."""
    from pipelines.data.recording import read_recording
    from pipelines.models.mob import MOBFrictionDetector

    mob = MOBFrictionDetector()
    mob.fit([read_recording(path)])
    state = mob.state
    return state.friction[0], state.friction[4], state.sigma_nm.max(axis=0)


def robust_z(value: np.ndarray, fleet: np.ndarray) -> np.ndarray:
    """Robust z-score per joint: 0.6745 (x − median) / MAD over the fleet's units."""
    median = np.median(fleet, axis=0)
    mad = np.maximum(np.median(np.abs(fleet - median), axis=0), 1e-9)
    return 0.6745 * (value - median) / mad


def unit_health(unit_paths: list[Path], fleet_paths: list[Path], z_limit: float = 3.5):
    """The UnitHealth block of a unit (its first recording) held against the fleet's recordings."""
    from pipelines.report.verdict import FleetFriction, JointHealth, UnitHealth

    coulomb, viscous, residual = friction_figures(unit_paths[0])
    fleet = [friction_figures(p) for p in fleet_paths]
    fc, fv = np.array([f[0] for f in fleet]), np.array([f[1] for f in fleet])
    zc, zv = robust_z(coulomb, fc), robust_z(viscous, fv)
    joints = []
    for j in range(6):
        flagged = bool(abs(zc[j]) > z_limit or abs(zv[j]) > z_limit)
        reason = f"Coulomb friction {coulomb[j]:.2f} Nm, z = {zc[j]:.1f}" if abs(zc[j]) > z_limit else (
            f"viscous friction {viscous[j]:.2f} Nm·s/rad, z = {zv[j]:.1f}" if flagged else None)
        joints.append(JointHealth(joint=j + 1, coulomb_nm=coulomb[j], viscous_nm_s_per_rad=viscous[j],
                                  residual_std_nm=residual[j], z_coulomb=zc[j], z_viscous=zv[j], flagged=flagged,
                                  reason=reason))
    return UnitHealth(joints=joints, z_limit=z_limit, flagged=any(j.flagged for j in joints),
                      fleet=FleetFriction(serials=[p.stem for p in fleet_paths], coulomb_nm=fc.tolist(),
                                          viscous_nm_s_per_rad=fv.tolist()))


def _job(data, root: Path, name: str, target: list[Path], fpn_limit: float):
    from pipelines.jobs.finetune_job import FinetuneJobSpec, run_finetune_job

    gates = root / f"{name}_gates.toml"
    gates.write_text(LENIENT.format(fpn=fpn_limit))
    spec = FinetuneJobSpec(baseline=data.baseline_dir, target=target, source_collisions=data.source_pool,
                           out=root / "jobs" / name, gates=gates, holdout_minutes=1.0, max_epochs=2,
                           batch_size=256, threads=1)
    return run_finetune_job(spec)


def _verdict(serial: str, result, upload: list[Path], health, hours: int):
    from pipelines.data.recording import read_recording
    from pipelines.report.verdict import InstallRecord, ModelRef, UnitVerdict

    header = read_recording(upload[0]).header
    accepted = result.accepted
    model = ModelRef(name=f"unit/{serial}", version=1, sha256="ab" * 32, parent="mnn-ur5:1") if accepted else None
    started = T0 + timedelta(hours=hours)
    return UnitVerdict(
        serial=serial, robot_model=header.robot_model, tool_kg=header.tool_mass_kg, station="eol-1",
        started_at=started, finished_at=started + timedelta(minutes=70), outcome="accepted" if accepted else "rejected",
        exit_code=0 if accepted else 1, reasons=[] if accepted else [result.verdict.summary()],
        upload_sha256="cd" * 32, job_id=f"job-{serial}", job_dir=result.out, model=model, health=health,
        install=InstallRecord(version=1, sha256="ab" * 32, acknowledged_at=started + timedelta(minutes=69))
        if accepted else None, timings_s={"upload": 12.0, "job": 40.0})


@pytest.fixture(scope="session")
def unit_verdicts(transfer_data, tmp_path_factory):
    """{serial: UnitVerdict} of the three units, with their job folders under a tmp root."""
    root = tmp_path_factory.mktemp("report")
    tgt4 = _simulate_unit(root, "TGT-4", defect=False)
    tgt9 = _simulate_unit(root, "TGT-9", defect=True)
    fleet = transfer_data.source_free + transfer_data.source_pool + transfer_data.target_upload + tgt4
    healthy = [p for p in fleet if "TGT-3" not in p.name]
    return {
        "TGT-3": _verdict("TGT-3", _job(transfer_data, root, "tgt3", transfer_data.target_upload, 1e5),
                          transfer_data.target_upload, unit_health(transfer_data.target_upload, healthy), 0),
        "TGT-4": _verdict("TGT-4", _job(transfer_data, root, "tgt4", tgt4, 10.0), tgt4, None, 1),
        "TGT-9": _verdict("TGT-9", _job(transfer_data, root, "tgt9", tgt9, 1e5), tgt9,
                          unit_health(tgt9, fleet), 2),
    }
