"""Detectors trained and judged on the real M0609 logs (`fleet experiment real`, docs/real.md).

Each *recipe* is one way to build a detector from the real training split (pipelines.experiments
.real_logs: whole files, never cut): the paper's recipe as `fleet train --detector mnn --input
ver4` ships it, one-change variants of it (the ablation of the delay's causes), the fixed and best
recipes, and the MOB + friction detector under its threshold policies. A learned recipe is trained
once per seed; its per-sample scores on the training and validation logs are cached (npz beside
the model, keyed by the recipe's options and the data hashes), so the table renders without
retraining. Figures per seed (pipelines.experiments.real_metrics): at the shipped threshold, at a
threshold calibrated on the training logs for an FP budget (judged on validation), and at a
matched FP rate on validation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.atomic import atomic_write, write_json_atomic
from pipelines.data.recording import Recording
from pipelines.experiments.real_metrics import (
    CF_MS,
    RealFigures,
    at_budget,
    at_miss_budget,
    figures,
    least_missed,
    miss_curve,
    threshold_for_budget,
)
from pipelines.models.base import Detector

__all__ = ["RECIPES", "Recipe", "SeedFigures", "recipe_scores", "seed_figures"]

#: The default false-alarm budget the operating points are chosen for, per free-motion hour.
FP_BUDGET_PER_H = 30.0


@dataclass(frozen=True)
class Recipe:
    """One detector recipe: type, `train_detector` options, what it changes, and its CLI form."""

    name: str
    detector: str
    options: dict[str, Any] = field(default_factory=dict)
    summary: str = ""
    cli: str = ""
    labels: str = "switch"
    #: A training log left out of fitting; the threshold is calibrated on its free motion instead.
    calibration_log: str | None = None
    #: "mob": the network sees τ_MOB; "friction-compensated": τ_MOB − τ_f, friction fitted on training free motion.
    residual: str = "mob"
    #: k0 (1/s) τ_MOB is recomputed at before training and scoring (None: the import map's, 20 /s).
    observer_gain: float | None = None

    @property
    def learned(self) -> bool:
        """True for trained networks (three seeds), False for the fitted MOB detector (one fit)."""
        return self.detector != "mob"


#: What the shipped recipe differs in from today's defaults; every one-change variant keeps it.
_SHIPPED = {"val_fraction": 0.15}
_TRAIN = "fleet train --data <train split> --detector mnn --input ver4 --seed S"
RECIPES: dict[str, Recipe] = {r.name: r for r in (
    Recipe("shipped", "mnn", {"val_fraction": 0.15},
           "the paper's recipe as `fleet train` shipped it (fast preset, last 15 % of each log held out for the "
           "best epoch)", _TRAIN + " --val-fraction 0.15"),
    Recipe("full-data", "mnn", {"val_fraction": 0.0},
           "no time-split validation share: train on all of each log (now `fleet train`'s default)", _TRAIN),
    Recipe("onset-ignore", "mnn", {**_SHIPPED, "onset_ignore_ms": 100.0},
           "leave out windows in the first 100 ms of a label (switch ahead of torque)",
           _TRAIN + " --val-fraction 0.15 --onset-ignore-ms 100"),
    Recipe("response-labels", "mnn", dict(_SHIPPED), "labels start at the torque response, not at the switch "
           "(pipelines.experiments.real_labels)", _TRAIN + " --val-fraction 0.15 on relabelled logs",
           labels="response"),
    Recipe("robust-scaler", "mnn", {**_SHIPPED, "scaler_quantile": 0.001},
           "scale on the 0.1 / 99.9 % quantiles, not the extremes",
           _TRAIN + " --val-fraction 0.15 --scaler-quantile 0.001"),
    Recipe("paper-batch", "mnn", {**_SHIPPED, "batch_size": 1000},
           "the paper's batch of 1000 (fast preset otherwise)", _TRAIN + " --val-fraction 0.15 --batch-size 1000"),
    Recipe("paper-preset", "mnn", {**_SHIPPED, "preset": "paper"},
           "the paper's whole schedule: batch 1000, Adam lr 1e-5 constant, 500 epochs (reference/003 §II-E)",
           _TRAIN + " --val-fraction 0.15 --preset paper"),
    Recipe("heldout-calibration", "mnn", {"val_fraction": 0.0},
           "the fixed recipe trained without tool log 6; its threshold is calibrated on log 6's free motion, "
           "which it never saw (a unit's threshold set on its held-out upload)",
           "fleet train --data <train split without tool5kg_log6> --detector mnn --input ver4 --seed S",
           calibration_log="tool5kg_log6.csv.gz"),
    Recipe("friction-input", "mnn", {"val_fraction": 0.0},
           "the fixed recipe on the friction-compensated residual τ_MOB − τ_f (Coulomb + viscous fitted on the "
           "training logs' free motion) in place of τ_MOB", _TRAIN + " on logs whose τ_MOB is friction-compensated",
           residual="friction-compensated"),
    Recipe("fast-observer", "mnn", {"val_fraction": 0.0},
           "the fixed recipe on τ_MOB recomputed at k0 = 100 /s in place of 20 /s (a 10 ms observer time "
           "constant, not 50 ms)", _TRAIN + " on logs imported with observer_gain = 100", observer_gain=100.0),
    Recipe("mob-paper", "mob", {"policy": "paper"},
           "MOB + friction, thresholds 25 % / 100 % of the max training error (eq. 18)",
           "fleet train --detector mob --mob-policy paper"),
    Recipe("mob-ksigma", "mob", {"policy": "ksigma"},
           "MOB + friction, k·σ per joint and standstill/motion, k for the best training event F1",
           "fleet train --detector mob --mob-policy ksigma"),
    Recipe("mob-budget", "mob", {"policy": "budget"},
           "MOB + friction, k·σ per joint and standstill/motion, k for ≤ 30 FPn/h on training free motion",
           "fleet train --detector mob --mob-policy budget"),
)}


def _key(recipe: Recipe, seed: int, data_sha256: Sequence[str]) -> str:
    fields: dict[str, Any] = {"detector": recipe.detector, "options": recipe.options, "seed": seed,
                              "data": list(data_sha256)}
    if recipe.labels != "switch":
        fields["labels"] = recipe.labels
    if recipe.calibration_log is not None:
        fields["calibration_log"] = recipe.calibration_log
    if recipe.residual != "mob":
        fields["residual"] = recipe.residual
    if recipe.observer_gain is not None:
        fields["observer_gain"] = recipe.observer_gain
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _save_scores(path: Path, scores: Sequence[np.ndarray]) -> None:
    def write(fh: Any) -> None:
        np.savez(fh, *[np.asarray(s, dtype=np.float32) for s in scores])
    atomic_write(path, write)


def _load_scores(path: Path, count: int) -> list[np.ndarray] | None:
    try:
        with np.load(path) as data:
            scores = [data[f"arr_{i}"] for i in range(count)]
    except (OSError, KeyError, ValueError):
        return None
    return scores if len(scores) == count else None


def _friction_compensated(fit_on: Sequence[Recording], *more: Sequence[Recording]) -> list[list[Recording]]:
    """Every recording with τ_MOB replaced by τ_MOB − τ_f, the friction fitted on `fit_on`'s free motion."""
    from pipelines.experiments.real_labels import fit_residual

    residual = fit_residual(fit_on)

    def swap(rec: Recording) -> Recording:
        tau = residual.external_torque(rec).astype(rec.tau_mob.dtype)
        return dataclasses.replace(rec, signals={**rec.signals, "tau_mob": tau})
    return [[swap(r) for r in recs] for recs in (fit_on, *more)]


def detector_score(detector: Detector, recording: Recording) -> np.ndarray:
    """Per-sample score in [0, 1]: P(collision) of a network; ratio / (1 + ratio) of the MOB detector.

    The MOB's own thresholds then sit at 0.5, and its ranking is kept above its 0.99 saturation.
    """
    ratio_of = getattr(detector, "settled_ratio", None)
    if ratio_of is None:
        return np.asarray(detector.score(recording), dtype=np.float32)
    ratio = ratio_of(recording)
    return (ratio / (1.0 + ratio)).astype(np.float32)


def recipe_scores(recipe: Recipe, seed: int, train: Sequence[Recording], validation: Sequence[Recording],
                  work_dir: Path, data_sha256: Sequence[str], threads: int = 1,
                  log: Callable[[str], None] = lambda _: None,
                  left_out: Sequence[int] = ()) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Return (training-log scores, validation-log scores) of `recipe` at `seed`, trained or from cache.

    `left_out`: indices of training logs not fitted on (still scored: the recipe calibrates on them)."""
    from pipelines.train import train_detector

    gain = recipe.observer_gain
    if gain is not None and any(abs(g - gain) > 1e-9 for r in (*train, *validation) for g in r.header.observer_gain):
        raise ValueError(f"recipe {recipe.name!r} scores τ_MOB at k0 = {gain:g} /s; recompute the recordings "
                         "with pipelines.experiments.real_labels.with_observer_gain first")
    folder = Path(work_dir) / f"{recipe.name}-s{seed}-{_key(recipe, seed, data_sha256)}"
    cached = [_load_scores(folder / f"{split}.npz", len(recs))
              for split, recs in (("train", train), ("validation", validation))]
    if cached[0] is not None and cached[1] is not None:
        return cached[0], cached[1]
    log(f"training {recipe.name} seed {seed} → {folder}")
    options = dict(recipe.options)
    skip = set(left_out)
    fit_on: Sequence[Recording] = [r for i, r in enumerate(train) if i not in skip]
    if recipe.labels == "response":
        from pipelines.experiments.real_labels import align_labels, fit_residual

        residual = fit_residual(train)
        fit_on = [align_labels(r, residual) for r in fit_on]
    if recipe.residual == "friction-compensated":
        fit_on, train, validation = _friction_compensated(fit_on, train, validation)
    if recipe.learned:
        options.setdefault("num_threads", threads)
    model = train_detector(recipe.detector, "ver4", fit_on, out_dir=folder / "model", seed=seed, **options)
    out = []
    for split, recs in (("train", train), ("validation", validation)):
        scores = [detector_score(model, r) for r in recs]
        _save_scores(folder / f"{split}.npz", scores)
        out.append(scores)
    write_json_atomic(folder / "recipe.json", {"recipe": recipe.name, "options": recipe.options, "seed": seed,
                                               "data_sha256": list(data_sha256)})
    return out[0], out[1]


POINTS = ("shipped", "shipped_cf", "calibrated", "calibrated_cf", "matched", "matched_wide", "from_response",
          "matched_cf", "matched_wide_cf", "from_response_matched", "fewest_missed")
#: A wider matched budget: the validation logs hold 0.1 free-motion hours, so 30/h is 3 false alarms.
WIDE_BUDGET_PER_H = 100.0


@dataclass(frozen=True)
class SeedFigures:
    """One seed's validation figures: own threshold and calibrated (each without and with CF), matched."""

    seed: int
    shipped: RealFigures
    shipped_cf: RealFigures
    calibrated: RealFigures
    calibrated_cf: RealFigures
    matched: RealFigures
    matched_wide: RealFigures
    from_response: RealFigures
    matched_cf: RealFigures
    matched_wide_cf: RealFigures
    #: The budget's matched threshold judged against labels at the torque response.
    from_response_matched: RealFigures
    #: Over all thresholds on validation: the fewest misses, and the cheapest point within the DF goal.
    fewest_missed: RealFigures
    goal_df: RealFigures | None

    def to_json(self) -> dict[str, Any]:
        """Return the figures as plain JSON, one object per operating point (goal_df may be null)."""
        goal = None if self.goal_df is None else self.goal_df.model_dump(mode="json")
        return {"seed": self.seed, **{k: getattr(self, k).model_dump(mode="json") for k in POINTS}, "goal_df": goal}

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> SeedFigures:
        """Rebuild from `to_json` output."""
        goal = payload["goal_df"]
        return cls(seed=int(payload["seed"]), **{k: RealFigures.model_validate(payload[k]) for k in POINTS},
                   goal_df=None if goal is None else RealFigures.model_validate(goal))


def seed_figures(seed: int, train_scores: Sequence[np.ndarray], val_scores: Sequence[np.ndarray],
                 train: Sequence[Recording], validation: Sequence[Recording], own_threshold: float,
                 aligned: Sequence[Recording], budget_per_h: float = FP_BUDGET_PER_H,
                 calibrate_on: Sequence[int] | None = None) -> SeedFigures:
    """Validation figures: at the detector's own threshold, calibrated on training logs, matched on validation.

    `calibrate_on`: the training logs (indices) whose free motion sets the calibrated thresholds
    (default: all of them).
    `aligned` are the validation logs with labels starting at the torque response
    (pipelines.experiments.real_labels): `from_response` and `from_response_matched` are the wide and
    the budget's matched points judged on them. `fewest_missed` and `goal_df` read the miss curve
    over all thresholds (pipelines.experiments.real_metrics.miss_curve).
    The `_cf` points choose their threshold with the CF on (a CF tuned to the false-alarm budget).
    """
    chosen = range(len(train)) if calibrate_on is None else calibrate_on
    cal_scores, cal_logs = [train_scores[i] for i in chosen], [train[i] for i in chosen]
    t_plain = threshold_for_budget(cal_scores, cal_logs, budget_per_h)
    t_cf = threshold_for_budget(cal_scores, cal_logs, budget_per_h, CF_MS)
    wide = at_budget(val_scores, validation, WIDE_BUDGET_PER_H)
    matched = at_budget(val_scores, validation, budget_per_h)
    curve = miss_curve(val_scores, validation)
    return SeedFigures(seed=seed, shipped=figures(val_scores, validation, own_threshold),
                       shipped_cf=figures(val_scores, validation, own_threshold, CF_MS),
                       calibrated=figures(val_scores, validation, t_plain),
                       calibrated_cf=figures(val_scores, validation, t_cf, CF_MS),
                       matched=matched, matched_wide=wide,
                       from_response=figures(val_scores, aligned, wide.threshold),
                       matched_cf=at_budget(val_scores, validation, budget_per_h, CF_MS),
                       matched_wide_cf=at_budget(val_scores, validation, WIDE_BUDGET_PER_H, CF_MS),
                       from_response_matched=figures(val_scores, aligned, matched.threshold),
                       fewest_missed=least_missed(curve), goal_df=at_miss_budget(curve))
