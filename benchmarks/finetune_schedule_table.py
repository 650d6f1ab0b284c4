"""Markdown table of benchmarks/finetune_schedule.sh's jobs: wall time, the job's gate figures, the target test set.

    .venv/bin/python benchmarks/finetune_schedule_table.py [runs/finetune-schedule]

One row per job: the wall time of `fleet finetune` (times.txt), what its own gates measured
(verdict.json: source-holdout DF and DD, target-holdout FPn with CF), and `fleet evaluate` of its
model on the target unit's test recordings (collisions a production line would not have).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

HEAD = ("| job | wall s | gate: source DF % | gate: DD mean / p95 ms | gate: holdout FPn/h (CF) | target test DF "
        "| DD ms mean / median / p95 | FPn/h (95 % upper) | DF (CF) | DD ms (CF) | FPn/h (CF) | F1 @ 0.5 / 0.99 "
        "| ROC-AUC |")


def row(folder: Path, name: str, seconds: float) -> str:
    """One table row for job `name` (folder/name, folder/name-test-cf{1,3}.json)."""
    checks = {c["name"]: c["measured"] for c in json.loads((folder / name / "verdict.json").read_text())["checks"]}
    raw, cf = (json.loads((folder / f"{name}-test-cf{k}.json").read_text()) for k in (1, 3))
    dd, f1 = raw["detection_delay_ms"], [p["f1"] for p in raw["per_sample"]]
    cells = [name, f"{seconds:.0f}", f"{checks['detection.df_rate'] * 100:.1f}",
             f"{checks['detection.dd_mean_ms']:.1f} / {checks['detection.dd_p95_ms']:.0f}",
             f"{checks['false_positives.fpn_per_hour_cf']:.1f}", f"{raw['missed']}/{raw['events']}",
             f"{dd['mean']:.1f} / {dd['median']:.1f} / {dd['p95']:.1f}",
             f"{raw['fpn_per_hour']:.1f} (≤ {raw['fpn_per_hour_upper95']:.1f})", f"{cf['missed']}/{cf['events']}",
             f"{cf['detection_delay_ms']['mean']:.1f}", f"{cf['fpn_per_hour']:.1f}", f"{f1[0]:.3f} / {f1[1]:.3f}",
             f"{raw['roc_auc']:.4f}"]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    """Print the table for the folder given (default runs/finetune-schedule)."""
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/finetune-schedule")
    print(HEAD)
    print("|" + "---|" * HEAD.count(" | ") + "---|")
    for line in (folder / "times.txt").read_text().splitlines():
        m = re.fullmatch(r"(\S+) seed (\d+): ([\d.]+) s", line.strip())
        if m:
            print(row(folder, f"{m[1]}-s{m[2]}", float(m[3])))


if __name__ == "__main__":
    main()
