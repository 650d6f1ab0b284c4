"""Real inputs for report tests: three twin units through real fine-tune jobs, verdicts as the station writes them.

- TGT-3: the shared target upload, lenient gates: accepted, healthy.
- TGT-4: another unit, a false-alarm gate of 10 /h that one minute of holdout cannot prove: rejected.
- TGT-9: a unit whose joint 3 drags (Coulomb friction x3, a fault injected into the twin's unit draw):
  accepted, with a health flag.
Unit health: pipelines.acceptance.health on the units' first recording against healthy twin units
with the same tool.
"""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

LENIENT = (Path(__file__).resolve().parents[1] / "lenient_gates.toml").read_text().replace(
    "fpn_per_hour_upper95_max_cf = 100000", "fpn_per_hour_upper95_max_cf = {fpn}")
DEFECT_JOINT, DEFECT_FACTOR = 2, 3.0  # joint 3 (index 2) drags
T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def _simulate_unit(root: Path, serial: str, defect: bool, tools: tuple[float, ...] = (2.0, 0.0),
                   seconds: float = 65) -> list[Path]:
    """Free-motion recordings of a twin unit (one per tool, kg), optionally with a dragging joint."""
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
        for i, tool in enumerate(tools):
            rec = simulate(twin_config("ur5"), Session(serial, 3, "free_motion", tool, seconds, session=f"u{i}"))
            paths.append(write_recording(rec, root / f"{serial}_free_{tool:g}_u{i}.parquet"))
    return paths


def unit_health(unit_paths: list[Path], fleet_paths: list[Path]):
    """The UnitHealth of a unit (its first recording, 2 kg tool) held against the fleet's units' recordings."""
    from pipelines.acceptance.health import assess_unit_health, identify_joint_friction
    from pipelines.data.recording import read_recording

    fleet = [identify_joint_friction(read_recording(p)) for p in fleet_paths]
    return assess_unit_health(identify_joint_friction(read_recording(unit_paths[0])), fleet)


def _job(data, root: Path, name: str, target: list[Path], fpn_limit: float):
    from pipelines.jobs.finetune_job import FinetuneJobSpec, run_finetune_job

    gates = root / f"{name}_gates.toml"
    gates.write_text(LENIENT.format(fpn=fpn_limit))
    spec = FinetuneJobSpec(baseline=data.baseline_dir, target=target, source_collisions=data.source_pool,
                           out=root / "jobs" / name, gates=gates, holdout_minutes=1.0, max_epochs=1,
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
    # the fleet: healthy units' free motion with the same 2 kg tool as each unit's first recording
    fleet = [transfer_data.source_free[0], tgt4[0]] + [
        _simulate_unit(root, f"FLT-{i}", defect=False, tools=(2.0,), seconds=30)[0] for i in range(1, 7)]
    return {
        "TGT-3": _verdict("TGT-3", _job(transfer_data, root, "tgt3", transfer_data.target_upload, 1e5),
                          transfer_data.target_upload, unit_health(transfer_data.target_upload, fleet), 0),
        "TGT-4": _verdict("TGT-4", _job(transfer_data, root, "tgt4", tgt4, 10.0), tgt4, None, 1),
        "TGT-9": _verdict("TGT-9", _job(transfer_data, root, "tgt9", tgt9, 1e5), tgt9,
                          unit_health(tgt9, fleet), 2),
    }
