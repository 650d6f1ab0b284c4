"""The import path on the real Doosan M0609 sample: observer residual and MOB + friction detector.

Imports both shared CSV logs with deploy/import_maps/doosan_m0609.toml (τ_MOB with the M0609 URDF,
rotor inertia, k0 = 20 /s), fits the MOB + friction detector on random_free_log7 and scores
random_collision_log4 with the evaluation contract (threshold 0.99, no CF, grace 50 ms, onset
tolerance 200 ms because the switch labels rise up to 20 samples early). Prints DD / DF / FPn and
ROC-AUC for both threshold policies, with and without separate standstill thresholds, and the raw
observer's ROC-AUC. Also prints import speed (rows/s) against the bare CSV read in this process.

    .venv/bin/python benchmarks/real_m0609.py      # FLEET_SHARED=/path/to/shared to point elsewhere

The sample is small (81.7 s, 18 events, ~69 s of free motion): one false alarm is ~52 FPn/h.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.csv as pa_csv

from pipelines.data.importer import import_file
from pipelines.data.recording import Recording
from pipelines.evaluate import evaluate_detection, ranking_aucs
from pipelines.evaluate.events import runs_of
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.train.mob_fit import fit_mob

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "deploy" / "import_maps" / "doosan_m0609.toml"
TOLERANCE_SAMPLES = 20


def sample_dir() -> Path | None:
    """Return the shared M0609 sample folder (FLEET_SHARED or <repo>/../shared), None if absent."""
    shared = Path(os.environ.get("FLEET_SHARED", REPO.parent / "shared"))
    folder = shared / "datasets" / "doosan_m0609_sample"
    return folder if (folder / "random_collision_log4.csv").is_file() else None


def tolerant_auc(score: np.ndarray, rec: Recording) -> float | None:
    """ROC-AUC leaving out the first 200 ms of each labelled event (labels rise early)."""
    keep = np.ones(len(rec), dtype=bool)
    for onset in runs_of(rec.collision, rec.segment_start).start:
        keep[onset:onset + TOLERANCE_SAMPLES] = False
    return ranking_aucs(score[keep], rec.collision[keep])[0]


def import_both(folder: Path, out: Path) -> tuple[dict[str, Recording], float, float]:
    """Import both logs; return the recordings, import rows/s and bare CSV-read rows/s."""
    t0 = time.perf_counter()
    recs = {name: import_file(folder / f"{name}.csv", MAP, folder / "m0609.urdf", out / f"{name}.parquet")
            for name in ("random_collision_log4", "random_free_log7")}
    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    for name in recs:
        pa_csv.read_csv(folder / f"{name}.csv")
    t_read = time.perf_counter() - t0
    rows = sum(len(r) for r in recs.values())
    return recs, rows / t_import, rows / t_read


def detector_row(cfg: MOBConfig, free: Recording, coll: Recording) -> str:
    """Fit on free, score coll; return one printed line of DD / DF / FPn / AUC."""
    det = MOBFrictionDetector(cfg)
    fit_mob(det, [free])
    score = det.score(coll)
    r = evaluate_detection(score, coll.collision, threshold=0.99, cf_ms=10, grace_ms=50,
                           onset_tolerance_ms=200, dt_s=0.01, segments=coll.segment_start)
    dd = r.detection_delay_ms
    k = "-" if det.state.k is None else f"{det.state.k:g}"

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f}"

    return (f"{cfg.policy:7s} {str(cfg.split_standstill):6s} {cfg.rest_level:8s} {k:>5s} "
            f"{r.missed:>2d}/{r.events:<3d} {ms(dd.mean):>6s} {ms(dd.median):>6s} {ms(dd.p95):>6s} "
            f"{r.false_positives:>4d} {r.fpn_per_hour:>8.0f} {r.fpn_per_hour_upper95:>8.0f} "
            f"{r.roc_auc:>6.3f} {tolerant_auc(score, coll):>6.3f}")


def main() -> int:
    """Print the real-sample figures; exit 0 with a note when the shared sample is absent."""
    folder = sample_dir()
    if folder is None:
        print("shared M0609 sample not found (set FLEET_SHARED); nothing to measure")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        recs, import_rate, read_rate = import_both(folder, Path(tmp))
    coll, free = recs["random_collision_log4"], recs["random_free_log7"]
    print(f"import: {import_rate:,.0f} rows/s incl. observer + Parquet write "
          f"(bare CSV read {read_rate:,.0f} rows/s, ratio {read_rate / import_rate:.0f}x)")
    spread = free.tau_mob.astype(float).std(axis=0)
    raw = np.max(np.abs(coll.tau_mob) / spread, axis=1)
    print(f"raw observer max_j |tau_MOB|/free spread: ROC-AUC {ranking_aucs(raw, coll.collision)[0]:.3f}, "
          f"{tolerant_auc(raw, coll):.3f} with 200 ms onset tolerance")
    print("\nMOB + friction, fitted on random_free_log7, scored on random_collision_log4 "
          "(threshold 0.99, grace 50 ms, onset tolerance 200 ms)")
    print("policy  split  rest         k     DF  DDmean  DDmed  DDp95   FP    FPn/h  FPn95/h    AUC  AUCtol")
    for policy in ("paper", "ksigma"):
        for split, rest in ((True, "fitted"), (False, "fitted"), (True, "coulomb"), (False, "coulomb")):
            print(detector_row(MOBConfig(policy=policy, split_standstill=split, rest_level=rest), free, coll))
    print("\nFPn/h over ~69 s of free motion outside the event windows (one false alarm = ~52/h); DD counts "
          "from the switch onset, which leads the torque response by 0-200 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
