"""The fine-tuning job: baseline + one target unit's EOL upload → gated ONNX model for that unit.

Entry point for the CLI and the fleet service: `run_finetune_job(spec)`. Steps: split the upload by
time (the holdout is never trained on), mix source collisions at r_col (a number, or 'auto': a line
search within 0.3125–10 %, from 10 % down, for the sensitivity of the baseline on its own units, capped
at the gate's mean-DD limit), fine-tune, optionally calibrate the unit's threshold on a calibration slice,
evaluate on the holdouts, check the gates, and export `model.onnx` only when they pass. The
verdict, resolved config, tries and curves are always written.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any, Final, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

from pipelines.acceptance.gates import GateFile, GateVerdict, check_gates, load_gates
from pipelines.atomic import write_json_atomic
from pipelines.data.recording import Recording, content_hash, read_recording
from pipelines.dynamics.robot import file_sha256
from pipelines.evaluate import DetectionReport, clopper_pearson_upper, evaluate_many
from pipelines.evaluate.scoring import evaluate_detectors, score_recordings
from pipelines.export import OnnxArtifactError, export_detector, load_onnx_detector, score_recording_onnx
from pipelines.models.base import load_detector
from pipelines.models.neural import NeuralDetector
from pipelines.train.config import FINETUNE_DEFAULTS
from pipelines.train.finetune import finetune_network
from pipelines.train.fit import training_software
from pipelines.train.mixture import (
    MixtureError,
    TimeSplit,
    describe,
    free_windows,
    mix,
    source_windows,
    split_source,
    split_target,
)

JOB_SCHEMA_VERSION: Final = 1
THRESHOLD_CANDIDATES = (0.99, 0.995, 0.998, 0.999, 0.9995, 0.9998, 0.9999)


class FinetuneJobError(ValueError):
    """A fine-tuning job that cannot run: bad inputs, wrong baseline, export parity failure."""


class LineSearch(BaseModel):
    """The automatic collision-ratio search (reference/003 §IV-D)."""

    model_config = ConfigDict(extra="forbid")
    start: float = Field(0.1, gt=0, description="the first ratio tried: the top of the sweep, halved on false "
                                                "alarms (a start at 2.5 % doubled up to 10 % for most units)")
    min_ratio: float = Field(0.003125, gt=0, description="never halves below this (the paper's sweep: 0.3125 %)")
    max_ratio: float = Field(0.1, gt=0, description="never doubles above this (the paper's sweep: 10 %)")
    max_tries: int = Field(5, ge=1, le=12)
    dd_tolerance: float = Field(0.2, ge=0, description="mean DD may exceed the reference by this share")
    df_tolerance: float = Field(0.02, ge=0, description="DF rate may exceed the reference by this much")

    @model_validator(mode="after")
    def _start_in_range(self) -> LineSearch:
        if not self.min_ratio <= self.start <= self.max_ratio:
            raise ValueError(f"the first collision ratio {self.start:g} is outside "
                             f"[{self.min_ratio:g}, {self.max_ratio:g}]")
        return self


class FinetuneJobSpec(BaseModel):
    """Everything a fine-tuning job needs; written back fully resolved beside its outputs."""

    model_config = ConfigDict(extra="forbid")
    schema_version: Literal[1] = JOB_SCHEMA_VERSION
    baseline: Path
    target: list[Path] = Field(min_length=1)
    source_collisions: list[Path] = Field(min_length=1)
    out: Path
    gates: Path | None = None
    collision_ratio: float | Literal["auto"] = 0.025
    line_search: LineSearch = Field(default_factory=LineSearch)
    holdout_minutes: float = Field(15.0, gt=0)
    select_minutes: float = Field(10.0, gt=0, description="calibration slice for 'auto' and threshold calibration")
    source_holdout_fraction: float = Field(0.3, gt=0, lt=1)
    source_free_ratio: float = Field(
        0.1, ge=0, description="source free-motion windows (label 0) per target window added to the mixture"
    )
    calibrate_threshold: bool = False
    fpn_target_per_hour: float = Field(0.0, ge=0, description="threshold calibration: FPn/h allowed on the slice")
    freeze_modules: bool = False
    lr: float = Field(FINETUNE_DEFAULTS["lr"], gt=0)
    max_epochs: int = Field(FINETUNE_DEFAULTS["max_epochs"], ge=1)
    batch_size: int = Field(FINETUNE_DEFAULTS["batch_size"], ge=2, description="fine-tuning batch (windows per step)")
    threads: int | None = Field(FINETUNE_DEFAULTS["num_threads"], ge=1,
                                description="torch threads while fine-tuning; None keeps the process's")
    seed: int = 0
    model_version: str = "candidate"


class Try(BaseModel):
    """One fine-tuning run at one collision ratio, judged on the selection slice / source holdout."""

    collision_ratio: float
    target_windows: int
    collision_windows: int
    select_fpn_per_hour_cf: float | None
    select_fpn_upper95_cf: float | None
    source_df_rate: float | None
    source_dd_mean_ms: float | None
    source_dd_p95_ms: float | None = None
    chosen: bool = False


class FinetuneResult(BaseModel):
    """What a job produced: verdict, the chosen try, and where the files are."""

    accepted: bool
    verdict: GateVerdict
    collision_ratio: float
    threshold: float
    tries: list[Try]
    reference: dict[str, float | None]
    holdout_target: DetectionReport
    holdout_target_raw: DetectionReport
    holdout_source: DetectionReport
    model_path: Path | None
    out: Path


def _read_all(paths: list[Path]) -> list[Recording]:
    return [read_recording(p) for p in paths]


def _load_baseline(path: Path) -> NeuralDetector:
    detector = load_detector(path)
    if not isinstance(detector, NeuralDetector):
        raise FinetuneJobError(f"{path}: baseline must be a neural detector (mnn, fc, cnn1d), got {detector.type_name}")
    return detector


def _evaluate(detector: NeuralDetector, recordings: list[Recording], gates: GateFile, threshold: float,
              cf: bool = True) -> DetectionReport:
    return evaluate_detectors([detector], recordings, threshold=threshold, cf_ms=gates.cf_ms if cf else 1,
                              grace_ms=gates.grace_ms)


class _Context:
    """The split data and settings shared by every try of one job."""

    def __init__(self, spec: FinetuneJobSpec, gates: GateFile, baseline: NeuralDetector) -> None:
        self.spec, self.gates, self.baseline = spec, gates, baseline
        needs_select = spec.collision_ratio == "auto" or spec.calibrate_threshold
        target = _read_all(spec.target)
        self.target: TimeSplit = split_target(target, spec.holdout_minutes * 60,
                                              spec.select_minutes * 60 if needs_select else 0.0)
        source = _read_all(spec.source_collisions)
        self.seen_by_baseline = _seen_by_baseline(spec.baseline, source)
        self.source: TimeSplit = split_source(source, spec.source_holdout_fraction)
        _check_disjoint(self.target, self.source)
        iv, scaler = baseline.input_version, baseline._scaler()
        self.free = free_windows(self.target.train, iv, scaler)
        self.collisions, self.source_free = source_windows(self.source.train, iv, scaler)

    def run_try(self, ratio: float, index: int) -> tuple[NeuralDetector, Try]:
        spec = self.spec
        mixture = mix(self.free, self.collisions, ratio, spec.seed, self.source_free, spec.source_free_ratio)
        detector, _ = finetune_network(self.baseline, mixture, self.spec.out / "tries" / f"{index:02d}",
                                       seed=spec.seed, freeze_modules=spec.freeze_modules, lr=spec.lr,
                                       max_epochs=spec.max_epochs, batch_size=spec.batch_size,
                                       num_threads=spec.threads)
        source = _evaluate(detector, self.source.holdout, self.gates, self.gates.threshold)
        select = _evaluate(detector, self.target.select, self.gates, self.gates.threshold) \
            if self.target.select else None
        return detector, Try(collision_ratio=ratio, target_windows=len(self.free),
                             collision_windows=int(mixture.labels.sum()),
                             select_fpn_per_hour_cf=select.fpn_per_hour if select else None,
                             select_fpn_upper95_cf=select.fpn_per_hour_upper95 if select else None,
                             source_df_rate=source.df_rate, source_dd_mean_ms=source.detection_delay_ms.mean,
                             source_dd_p95_ms=source.detection_delay_ms.p95)


def _seen_by_baseline(baseline: Path, source: list[Recording]) -> int | None:
    """Return how many source recordings the baseline was trained on (train_config.json hashes); None unknown."""
    try:
        data = json.loads((baseline / "train_config.json").read_text(encoding="utf-8"))["data"]
        trained = {entry["content_sha256"] for entry in data}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return sum(content_hash(r) in trained for r in source)


def _check_disjoint(target: TimeSplit, source: TimeSplit) -> None:
    for split in (target, source):
        hashes = split.hashes()
        trained = set(hashes["train"])
        if trained & (set(hashes["select"]) | set(hashes["holdout"])):
            raise FinetuneJobError("a held-out slice has the same content as a training slice; refusing to run")


def _search(ctx: _Context, target: SensitivityTarget) -> tuple[NeuralDetector, list[Try]]:
    """Line search over r_col: halve on false alarms, double when less sensitive than `target`.

    It stays within [min_ratio, max_ratio] (the paper's sweep, 0.3125–10 %): beyond 10 % the
    mixture is mostly source collisions, and on the twin more of them no longer shortens the delay.
    """
    ls, limit = ctx.spec.line_search, ctx.gates.false_positives.fpn_per_hour_upper95_max_cf
    ratio, tries, models = ls.start, [], []
    for index in range(ls.max_tries):
        model, attempt = ctx.run_try(ratio, index)
        tries.append(attempt)
        models.append(model)
        fp_ok = attempt.select_fpn_upper95_cf is not None and attempt.select_fpn_upper95_cf <= limit
        sens_ok = _as_sensitive(attempt, target)
        if fp_ok and sens_ok:
            break
        nxt = ratio / 2 if not fp_ok else ratio * 2
        if ((not fp_ok and not sens_ok) or not ls.min_ratio <= nxt <= ls.max_ratio
                or any(abs(t.collision_ratio - nxt) < 1e-12 for t in tries)):
            break
        ratio = nxt
    best = _choose(tries, limit, target)
    tries[best].chosen = True
    return models[best], tries


class SensitivityTarget(NamedTuple):
    """What a try must reach on the held-out source collisions: mean DD (ms), DF rate (None: any) and
    p95 DD (ms; None: any)."""

    dd_mean_ms: float
    df_rate: float | None
    dd_p95_ms: float | None = None


def sensitivity_target(reference: dict[str, float | None], gates: GateFile, ls: LineSearch) -> SensitivityTarget:
    """Return the mean DD (ms), DF rate and p95 DD (ms) a try must reach on the held-out source collisions.

    The baseline's own sensitivity within the tolerances, but never less than the gates accept: a
    mean DD no slower than the gate's limit, a p95 DD within its limit, and (when the number of
    held-out collisions is known) no more misses than the gate's 95 % bound allows at that evidence
    size. A try that only matches a baseline the gates would reject is chosen only to be rejected.
    """
    ref_dd, ref_df = reference["dd_mean_ms"], reference["df_rate"]
    gate_dd = gates.detection.dd_mean_ms_max
    dd = gate_dd if ref_dd is None else min(ref_dd * (1 + ls.dd_tolerance), gate_dd)
    df = None if ref_df is None else ref_df + ls.df_tolerance
    events = reference.get("events")
    if df is not None and events:
        df = min(df, gate_df_rate(int(events), gates.detection.df_rate_upper95_max))
    return SensitivityTarget(dd, df, gates.detection.dd_p95_ms_max)


def gate_df_rate(events: int, df_upper95_max: float) -> float:
    """Return the largest measured DF rate k/n whose Clopper–Pearson 95 % bound passes the gate (−1: none)."""
    passing = [k for k in range(events + 1) if (clopper_pearson_upper(k, events) or 1.0) <= df_upper95_max]
    return max(passing) / events if passing else -1.0


def _as_sensitive(attempt: Try, target: SensitivityTarget) -> bool:
    if attempt.source_dd_mean_ms is None or attempt.source_df_rate is None:
        return False
    dd_ok = attempt.source_dd_mean_ms <= target.dd_mean_ms
    df_ok = target.df_rate is None or attempt.source_df_rate <= target.df_rate
    p95_ok = (target.dd_p95_ms is None or attempt.source_dd_p95_ms is None
              or attempt.source_dd_p95_ms <= target.dd_p95_ms)
    return dd_ok and df_ok and p95_ok


def _choose(tries: list[Try], limit: float, target: SensitivityTarget | None = None) -> int:
    """Pick the most sensitive try whose false alarms pass (one that reaches `target` first); otherwise
    the one with fewest false alarms."""
    def fpn(t: Try) -> float:
        return t.select_fpn_upper95_cf if t.select_fpn_upper95_cf is not None else float("inf")

    passing = [i for i, t in enumerate(tries) if fpn(t) <= limit]
    if passing:
        return min(passing, key=lambda i: (target is not None and not _as_sensitive(tries[i], target),
                                           tries[i].source_df_rate or 0.0, tries[i].source_dd_mean_ms or 1e9))
    return min(range(len(tries)), key=lambda i: fpn(tries[i]))


def calibrate_threshold(detector: NeuralDetector, recordings: list[Recording], gates: GateFile,
                        fpn_target_per_hour: float) -> float:
    """Return the lowest candidate threshold whose FPn/h (with CF) on `recordings` meets the target."""
    parts = score_recordings([detector], recordings)
    for threshold in THRESHOLD_CANDIDATES:
        if threshold < gates.threshold:
            continue
        report = evaluate_many(parts, threshold=threshold, cf_ms=gates.cf_ms, grace_ms=gates.grace_ms,
                               dt_s=1.0 / recordings[0].header.rate_hz)
        if (report.fpn_per_hour or 0.0) <= fpn_target_per_hour:
            return threshold
    return THRESHOLD_CANDIDATES[-1]


def _reference(ctx: _Context) -> dict[str, float | None]:
    """The sensitivity to match: the baseline on the held-out collisions of its own (source) units."""
    report = _evaluate(ctx.baseline, ctx.source.holdout, ctx.gates, ctx.gates.threshold)
    return {"dd_mean_ms": report.detection_delay_ms.mean, "df_rate": report.df_rate,
            "dd_p95_ms": report.detection_delay_ms.p95, "events": float(report.events)}


def _train(ctx: _Context, target: SensitivityTarget | None) -> tuple[NeuralDetector, list[Try]]:
    if target is not None:
        return _search(ctx, target)
    model, attempt = ctx.run_try(float(ctx.spec.collision_ratio), 0)
    attempt.chosen = True
    return model, [attempt]


def _training_hashes(ctx: _Context) -> list[str]:
    return sorted({content_hash(r) for r in ctx.target.train + ctx.source.train})


def baseline_sha256(baseline: Path) -> str:
    """The baseline's identity in the artifact: a hash of its detector files, not the folder's path, so the
    same job gives the same bytes wherever the baseline lives."""
    digest = hashlib.sha256()
    for part in sorted(p for p in baseline.iterdir() if p.is_file() and p.suffix in (".pt", ".json")):
        digest.update(f"{part.name}:{file_sha256(part)}\n".encode())
    return digest.hexdigest()


def _export(ctx: _Context, model: NeuralDetector, threshold: float, holdout: DetectionReport) -> Path:
    """Export model.onnx and prove the artifact scores the target holdout exactly as torch did."""
    path = ctx.spec.out / "model.onnx"
    export_detector(model, path, ctx.target.train[:1] + ctx.source.train[:1], model_version=ctx.spec.model_version,
                    threshold=threshold, cf_ms=ctx.gates.cf_ms, training_data_sha256=_training_hashes(ctx),
                    extra={"baseline": Path(ctx.spec.baseline).name, "serial": ctx.target.train[0].header.serial,
                           "baseline_sha256": baseline_sha256(Path(ctx.spec.baseline))})
    artifact = load_onnx_detector(path)
    parts = [(score_recording_onnx(artifact, r), r.collision, r.header.tool_mass_kg, r.segment_start)
             for r in ctx.target.holdout]
    onnx_report = evaluate_many(parts, threshold=threshold, cf_ms=ctx.gates.cf_ms, grace_ms=ctx.gates.grace_ms,
                                dt_s=1.0 / ctx.target.holdout[0].header.rate_hz)
    if onnx_report.false_positives != holdout.false_positives:
        path.unlink(missing_ok=True)
        raise FinetuneJobError(f"ONNX artifact gives {onnx_report.false_positives} false alarms on the holdout, "
                               f"torch {holdout.false_positives}; not exported")
    return path


def run_finetune_job(spec: FinetuneJobSpec) -> FinetuneResult:
    """Run one fine-tuning job end to end; write verdict.json, job.json, curves.csv and, if accepted, model.onnx."""
    spec.out.mkdir(parents=True, exist_ok=True)
    (spec.out / "model.onnx").unlink(missing_ok=True)  # a stale artifact must never look like this job's
    gates = load_gates(spec.gates)
    try:
        ctx = _Context(spec, gates, _load_baseline(spec.baseline))
    except MixtureError as exc:
        raise FinetuneJobError(str(exc)) from None
    reference = _reference(ctx)
    target = sensitivity_target(reference, gates, spec.line_search) if spec.collision_ratio == "auto" else None
    model, tries = _train(ctx, target)
    if target is not None:
        reference = {**reference, "target_dd_mean_ms": target.dd_mean_ms, "target_df_rate": target.df_rate,
                     "target_dd_p95_ms": target.dd_p95_ms}
    threshold = gates.threshold
    if spec.calibrate_threshold:
        threshold = calibrate_threshold(model, ctx.target.select, gates, spec.fpn_target_per_hour)
    holdout = _evaluate(model, ctx.target.holdout, gates, threshold)
    holdout_raw = _evaluate(model, ctx.target.holdout, gates, threshold, cf=False)
    source = _evaluate(model, ctx.source.holdout, gates, threshold)
    verdict = check_gates(gates, source, holdout, holdout_raw, ctx.seen_by_baseline)
    model.save(spec.out / "detector")
    chosen = next(i for i, t in enumerate(tries) if t.chosen)
    shutil.copyfile(spec.out / "tries" / f"{chosen:02d}" / "logs" / "metrics.csv", spec.out / "curves.csv")
    path, export_error = None, None
    if verdict.accepted:
        try:
            path = _export(ctx, model, threshold, holdout)
        except (OnnxArtifactError, FinetuneJobError) as exc:
            export_error = str(exc)
    result = FinetuneResult(accepted=verdict.accepted, verdict=verdict, collision_ratio=tries[chosen].collision_ratio,
                            threshold=threshold, tries=tries, reference=reference, holdout_target=holdout,
                            holdout_target_raw=holdout_raw, holdout_source=source, model_path=path, out=spec.out)
    _write_outputs(ctx, result)
    if export_error is not None:  # the verdict and the report are saved; no artifact is
        raise FinetuneJobError(f"the gates passed but no model was exported: {export_error} "
                               f"(verdict.json and report.json are in {spec.out})")
    return result


def _write_outputs(ctx: _Context, result: FinetuneResult) -> None:
    out = ctx.spec.out
    write_json_atomic(out / "verdict.json", result.verdict.model_dump(mode="json"))
    write_json_atomic(out / "report.json", result.model_dump(mode="json", exclude={"verdict"}))
    write_json_atomic(out / "job.json", {
        "spec": ctx.spec.model_dump(mode="json"), "gates": ctx.gates.model_dump(mode="json"),
        "split_minutes": {"target": describe(ctx.target), "source": describe(ctx.source)},
        "hashes": {"target": ctx.target.hashes(), "source": ctx.source.hashes()},
        "tries": [t.model_dump() for t in result.tries], "reference": result.reference,
        "threshold": result.threshold, "collision_ratio": result.collision_ratio,
        "target_files": [{"path": str(p), "sha256": file_sha256(p)} for p in ctx.spec.target]})


def manifest_extra(result: FinetuneResult, spec: FinetuneJobSpec, parent: tuple[str, int] | None = None) -> dict:
    """Return the training side of the registry manifest (registry ManifestExtra, schema 1) as JSON data."""
    job = json.loads((spec.out / "job.json").read_text())
    datasets = [{"name": f"{name}/{role}/{h[:12]}", "sha256": h, "role": role}  # one unique name per recording
                for name, roles in (("target-free-motion", job["hashes"]["target"]),
                                    ("source-collisions", job["hashes"]["source"]))
                for role, hashes in roles.items() for h in dict.fromkeys(hashes)]
    datasets += [{"name": f"upload/{f['sha256'][:12]}", "sha256": f["sha256"], "role": "upload", "uri": f["path"]}
                 for f in job.get("target_files", [])]  # the files as uploaded, by file hash
    metrics = {"df": result.holdout_source.missed, "events": result.holdout_source.events,
               "dd_mean_ms": result.holdout_source.detection_delay_ms.mean,
               "dd_p95_ms": result.holdout_source.detection_delay_ms.p95,
               "fpn_per_h_cf": result.holdout_target.fpn_per_hour,
               "fpn_per_h_cf_upper95": result.holdout_target.fpn_per_hour_upper95,
               "fpn_per_h_raw": result.holdout_target_raw.fpn_per_hour, "threshold": result.threshold}
    extra: dict[str, Any] = {
        "schema_version": 1, "datasets": datasets, "metrics": metrics,
        "gate": result.verdict.model_dump(mode="json"),
        "hyperparameters": {"r_col": result.collision_ratio, "learning_rate": spec.lr, "epochs": spec.max_epochs,
                            "seed": spec.seed, "extra": {"freeze_modules": spec.freeze_modules,
                                                         "holdout_minutes": spec.holdout_minutes,
                                                         "source_free_ratio": spec.source_free_ratio,
                                                         "batch_size": spec.batch_size}},
        "description": f"fine-tuned from {spec.baseline} on {len(spec.target)} target recording(s)",
        "software": training_software()}
    if parent is not None:
        extra["parent"] = {"name": parent[0], "version": parent[1]}
    return extra
