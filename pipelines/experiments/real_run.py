"""Run the real-arm comparison: every recipe and seed on the real split, figures as one typed JSON.

`run_real` imports the split (cached), trains or reloads each recipe per seed
(pipelines.experiments.real), adds the AND ensembles of two seeds of each learned recipe, and
returns a `RealResult` whose JSON sits beside docs/real.md, so the page re-renders without
retraining (`render_real`, pipelines.experiments.real_render).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pipelines.data.recording import Recording
from pipelines.experiments.real import FP_BUDGET_PER_H, RECIPES, SeedFigures, recipe_scores, seed_figures
from pipelines.experiments.real_labels import (
    SEPARABLE_AT_MS,
    align_labels,
    fit_residual,
    label_leads,
    separability,
    with_observer_gain,
)
from pipelines.experiments.real_logs import RealLogsMissing, import_split, nominal_robot, real_logs
from pipelines.experiments.real_metrics import CF_MS, GRACE_MS, ONSET_TOLERANCE_MS
from pipelines.experiments.runner import git_commit
from pipelines.models.mob import MOBFrictionDetector

__all__ = ["REAL_SCHEMA_VERSION", "RealResult", "RecipeResult", "run_real"]

REAL_SCHEMA_VERSION = 2
#: Observer gains (1/s) the label lead and the events' separability are compared at: the import map's and a fast one.
SEPARABILITY_GAINS = (20.0, 100.0)
#: The MNN's own alarm threshold (reference/003) and the MOB score's (ratio 1 ↦ 0.5).
OWN_THRESHOLD = {"mnn": 0.99, "mob": 0.5}


class RecipeResult(BaseModel):
    """One recipe's validation figures per seed (or seed pair for an ensemble)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    summary: str
    command: str
    members: list[str] = Field(description="per entry of `seeds`: the seed, or 's1+s2' for an ensemble")
    calibration_log: str | None = Field(None, description="the held-out training log the calibrated "
                                        "thresholds come from (None: all training logs)")
    seeds: list[dict[str, Any]]

    def figures(self) -> list[SeedFigures]:
        """Return the per-seed figures as typed objects."""
        return [SeedFigures.from_json(s) for s in self.seeds]


class SeparabilityFigures(BaseModel):
    """At one observer gain, on validation: the 3 σ first-crossing lead and the events' share above chance."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    observer_gain: float
    events: int
    pseudo_onsets: int
    lags_ms: list[float]
    separable: list[float] = Field(description="per lag: share of events above the 90th percentile of chance")
    chance_response: float = Field(description="share of pseudo-onsets with a first 3 σ 'response'")
    never_above: list[float] = Field(description="per WINDOW_QUANTILES: share of events whose window maximum "
                                     "stays at or below that quantile of the pseudo-onsets' maxima")
    leads_found: int
    lead_median_ms: float | None


class RealResult(BaseModel):
    """The whole comparison: provenance, evaluation settings, data files with sha256, recipes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: int = REAL_SCHEMA_VERSION
    command: str
    commit: str
    generated_utc: str
    data: list[dict[str, str]]
    onset_tolerance_ms: float = ONSET_TOLERANCE_MS
    grace_ms: float = GRACE_MS
    cf_ms: float = CF_MS
    fp_budget_per_h: float = FP_BUDGET_PER_H
    seeds: list[int]
    label_lead_ms: dict[str, list[float]] = Field(
        description="per split: events with a response found, then lead percentiles 10/25/50/75/90 (ms)")
    separability: list[SeparabilityFigures] = Field(default_factory=list)
    recipes: list[RecipeResult]

    @field_validator("schema_version")
    @classmethod
    def _known(cls, value: int) -> int:
        if value != REAL_SCHEMA_VERSION:
            raise ValueError(f"real-arm result schema {value} is not {REAL_SCHEMA_VERSION}, the one this "
                             f"build reads; rerun `fleet experiment real`")
        return value


def _leads(recordings: Sequence[Recording], residual: Any) -> list[float]:
    leads = label_leads(recordings, residual) * (1e3 / recordings[0].header.rate_hz)
    if leads.size == 0:
        return [0.0]
    return [float(leads.size), *(float(v) for v in np.percentile(leads, [10, 25, 50, 75, 90]))]


def _sample_leads(shared_dir: str | Path, work: Path) -> dict[str, list[float]]:
    """The label lead on the no-payload sample (friction fitted on its free-motion log), if it is there."""
    try:
        collision, free = import_split(shared_dir, "sample", work / "recordings")
    except RealLogsMissing:
        return {}
    return {"sample (no payload)": _leads([collision], fit_residual([free]))}


def _ensembles(name: str, per_seed: dict[int, tuple[list[np.ndarray], list[np.ndarray]]],
               train: Sequence[Recording], validation: Sequence[Recording],
               aligned: Sequence[Recording]) -> RecipeResult | None:
    """The AND ensemble of each pair of seeds (score = min of the two members)."""
    seeds = sorted(per_seed)
    pairs = [(a, b) for i, a in enumerate(seeds) for b in seeds[i + 1:]]
    if not pairs:
        return None
    rows, members = [], []
    for a, b in pairs:
        tr = [np.minimum(x, y) for x, y in zip(per_seed[a][0], per_seed[b][0], strict=True)]
        va = [np.minimum(x, y) for x, y in zip(per_seed[a][1], per_seed[b][1], strict=True)]
        rows.append(seed_figures(a, tr, va, train, validation, OWN_THRESHOLD["mnn"], aligned).to_json())
        members.append(f"s{a}+s{b}")
    recipe = RECIPES[name]
    return RecipeResult(name=f"{name}+ensemble", summary=f"AND ensemble of two seeds of '{name}'",
                        command=f"{recipe.cli} (two seeds), fleet evaluate --model A --model B",
                        members=members, seeds=rows)


class _Gains:
    """The splits and the fitted residual at each observer gain asked for, each made once.

    Gain None, or the import map's own, is the imported splits; another gain recomputes τ_MOB on
    both splits (`with_observer_gain`) and refits the friction residual on the training split.
    """

    def __init__(self, shared_dir: str | Path, train: Sequence[Recording], validation: Sequence[Recording]) -> None:
        self._shared, self._imported = shared_dir, validation[0].header.observer_gain
        self._splits: dict[float | None, tuple[Sequence[Recording], Sequence[Recording]]] = {None: (train, validation)}
        self._residuals: dict[float | None, MOBFrictionDetector] = {}

    def _key(self, gain: float | None) -> float | None:
        return None if gain is None or all(abs(g - gain) < 1e-9 for g in self._imported) else gain

    def splits(self, gain: float | None) -> tuple[Sequence[Recording], Sequence[Recording]]:
        """(train, validation) with τ_MOB at `gain`."""
        key = self._key(gain)
        if key not in self._splits:
            assert key is not None  # the imported splits are stored under None
            robot = nominal_robot(self._shared, "validation")
            train, validation = self._splits[None]
            self._splits[key] = (with_observer_gain(train, robot, key), with_observer_gain(validation, robot, key))
        return self._splits[key]

    def residual(self, gain: float | None) -> MOBFrictionDetector:
        """The friction-compensated residual fitted on the training split at `gain`."""
        key = self._key(gain)
        if key not in self._residuals:
            self._residuals[key] = fit_residual(self.splits(key)[0])
        return self._residuals[key]


def _separability(gains: _Gains) -> list[SeparabilityFigures]:
    """The label lead and the events' separability on validation, at each of SEPARABILITY_GAINS."""
    out = []
    for gain in SEPARABILITY_GAINS:
        validation, residual = gains.splits(gain)[1], gains.residual(gain)
        sep, leads = separability(validation, residual), _leads(validation, residual)
        out.append(SeparabilityFigures(observer_gain=gain, lags_ms=[float(v) for v in SEPARABLE_AT_MS],
                                       **{k: list(v) if isinstance(v, tuple) else v
                                          for k, v in dataclasses.asdict(sep).items()},
                                       leads_found=int(leads[0]), lead_median_ms=leads[3] if len(leads) == 6 else None))
    return out


def _left_out(calibration_log: str | None, train_names: Sequence[str]) -> list[int]:
    if calibration_log is None:
        return []
    if calibration_log not in train_names:
        raise ValueError(f"calibration log {calibration_log!r} is not in the training split {list(train_names)}")
    return [train_names.index(calibration_log)]


def run_real(shared_dir: str | Path, work_dir: str | Path, recipes: Sequence[str], seeds: Sequence[int],
             command: str, ensembles: Sequence[str] = (), threads: int = 1, max_epochs: int | None = None,
             log: Callable[[str], None] = lambda _: None) -> RealResult:
    """Train (or reload) every recipe × seed on the real split and return the validation figures.

    `max_epochs` caps every learned recipe's epochs (a reduced run; it keys the cache as well).
    """
    unknown = [r for r in recipes if r not in RECIPES]
    if unknown:
        raise ValueError(f"unknown real-arm recipe(s) {unknown}; known: {sorted(RECIPES)}")
    work = Path(work_dir)
    train = import_split(shared_dir, "train", work / "recordings")
    validation = import_split(shared_dir, "validation", work / "recordings")
    logs = [log_ for split in ("train", "validation") for log_ in real_logs(shared_dir, split)]
    train_names = [x.path.name for x in logs if x.split == "train"]
    hashes = [x.sha256 for x in logs]
    gains = _Gains(shared_dir, train, validation)
    residual = gains.residual(None)
    aligned = [align_labels(r, residual) for r in validation]
    leads = {"train": _leads(train, residual), "validation": _leads(validation, residual),
             **_sample_leads(shared_dir, work)}
    results = []
    for name in recipes:
        recipe = RECIPES[name]
        if recipe.learned and max_epochs is not None:
            recipe = dataclasses.replace(recipe, options={**recipe.options, "max_epochs": max_epochs})
        own = OWN_THRESHOLD["mob" if recipe.detector == "mob" else "mnn"]
        left_out = _left_out(recipe.calibration_log, train_names)
        tr, va = gains.splits(recipe.observer_gain)
        per_seed = {s: recipe_scores(recipe, s, tr, va, work / "models", hashes, threads, log, left_out)
                    for s in (seeds if recipe.learned else seeds[:1])}
        rows = [seed_figures(s, *per_seed[s], tr, va, own, aligned,
                             calibrate_on=left_out or None).to_json() for s in per_seed]
        results.append(RecipeResult(name=name, summary=recipe.summary, command=recipe.cli,
                                    members=[f"s{s}" for s in per_seed], seeds=rows,
                                    calibration_log=recipe.calibration_log))
        if name in ensembles and recipe.learned:
            pair = _ensembles(name, per_seed, train, validation, aligned)
            if pair is not None:
                results.append(pair)
    return RealResult(command=command, commit=git_commit(),
                      generated_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                      data=[{"split": x.split, "file": x.path.name, "sha256": x.sha256} for x in logs],
                      seeds=list(seeds), label_lead_ms=leads, separability=_separability(gains),
                      recipes=results)
