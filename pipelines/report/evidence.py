"""Per-sample evidence for a unit report: the job's held-out recordings re-scored with the job's model.

The fine-tune job saves counts (DD, DF, FPn) but no per-sample probabilities, so the report builder
re-derives the held-out slices exactly as the job cut them (same spec, same split functions), checks
their content hashes against `job.json`, and scores them with the exported `model.onnx` when the job
produced one, else with the fine-tuned torch detector it saved (`detector/`, a rejected job). The
re-scored counts are compared with the ones the gates judged (`Evidence.consistent`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pipelines.data.recording import Recording, content_hash, read_recording
from pipelines.evaluate import EventOutcome, alarms_from_probability, event_outcome, runs_of
from pipelines.report.model import Evidence, FalseAlarms, Trace
from pipelines.train.mixture import split_source, split_target

Scorer = Callable[[Recording], np.ndarray]
TRACE_BEFORE_MS, TRACE_AFTER_MS = 100.0, 300.0


def _samples(ms: float, rate_hz: float) -> int:
    return int(round(ms * rate_hz / 1e3))


def held_out(spec: dict[str, Any]) -> tuple[list[Recording], list[Recording]]:
    """Return (target holdout, source holdout) cut from the job spec's recordings as the job cut them."""
    needs_select = spec["collision_ratio"] == "auto" or spec["calibrate_threshold"]
    target = [read_recording(p) for p in spec["target"]]
    split = split_target(target, spec["holdout_minutes"] * 60, spec["select_minutes"] * 60 if needs_select else 0.0)
    source = split_source([read_recording(p) for p in spec["source_collisions"]], spec["source_holdout_fraction"])
    return split.holdout, source.holdout


#: float32 rounding of a softmax can land one ulp outside [0, 1]; farther out is a broken model.
ROUNDING = 1e-5


def unit_interval(probability: np.ndarray, where: str) -> np.ndarray:
    """Return P(collision) clipped to [0, 1] when it lies within float32 rounding of it; raise otherwise."""
    p = np.asarray(probability, dtype=np.float32)
    if p.size and (float(p.min()) < -ROUNDING or float(p.max()) > 1 + ROUNDING):
        raise ValueError(f"{where} gives probabilities in [{float(p.min())!r}, {float(p.max())!r}], outside [0, 1]")
    return np.clip(p, 0.0, 1.0)


def load_scorer(job_dir: Path) -> tuple[str, Scorer] | None:
    """Return ('onnx' | 'torch', recording → P(collision) per sample) for the job's model; None if neither."""
    if (job_dir / "model.onnx").is_file():
        from pipelines.export import load_onnx_detector, score_recording_onnx

        artifact = load_onnx_detector(job_dir / "model.onnx")
        return "onnx", lambda rec: unit_interval(score_recording_onnx(artifact, rec), f"{job_dir}/model.onnx")
    if (job_dir / "detector").is_dir():
        from pipelines.models.base import load_detector

        detector = load_detector(job_dir / "detector")
        return "torch", lambda rec: unit_interval(detector.score(rec), f"{job_dir}/detector")
    return None


def _alarms(prob: np.ndarray, rec: Recording, threshold: float, cf_ms: float) -> np.ndarray:
    dt = 1.0 / rec.header.rate_hz
    return alarms_from_probability(prob, threshold, max(cf_ms, dt * 1e3), dt, rec.segment_start)


def _trace(name: str, rec: Recording, prob: np.ndarray, alarms: np.ndarray, onset: int, first: int) -> Trace:
    rate = rec.header.rate_hz
    lo = max(0, onset - _samples(TRACE_BEFORE_MS, rate))
    hi = min(len(rec), onset + _samples(TRACE_AFTER_MS, rate))
    delay = None if first < 0 else max(first - onset, 0) * 1e3 / rate
    return Trace(recording=name, onset_s=onset / rate, detected=first >= 0, delay_ms=delay, rate_hz=rate,
                 start_offset_ms=(lo - onset) * 1e3 / rate,
                 probability=[round(float(p), 5) for p in prob[lo:hi]],
                 label=rec.collision[lo:hi].astype(int).tolist(), alarm=alarms[lo:hi].astype(int).tolist())


def _pick(events: list[tuple[int, float | None]], detected: int, missed: int) -> list[int]:
    """Indices of the traces to show: fastest, median and slowest detection, and the first missed ones."""
    hits = sorted((d, i) for i, (_, d) in enumerate(events) if d is not None)
    chosen = [hits[k][1] for k in sorted({0, len(hits) // 2, len(hits) - 1})][:detected] if hits else []
    misses = [i for i, (_, d) in enumerate(events) if d is None][:missed]
    return chosen + misses


class ScoredRecording(NamedTuple):
    """One held-out collision recording scored by a model: P(collision), its alarms, the matched events."""

    recording: Recording
    probability: np.ndarray
    alarms: np.ndarray
    events: EventOutcome

    def delays_ms(self) -> list[float | None]:
        """Return each event's detection delay in ms, in event order (None: missed)."""
        ms = 1e3 / self.recording.header.rate_hz
        return [None if first < 0 else float(max(first - start, 0) * ms)
                for first, start in zip(self.events.first_alarm, self.events.events.start, strict=True)]


def scored_events(recordings: list[Recording], scorer: Scorer, threshold: float, cf_ms: float,
                  grace_ms: float) -> list[ScoredRecording]:
    """Score each collision recording and match its alarms (threshold, CF, grace) to its labelled events."""
    out = []
    for rec in recordings:
        prob = scorer(rec)
        alarms = _alarms(prob, rec, threshold, cf_ms)
        events = event_outcome(alarms, rec.collision, rec.segment_start, _samples(grace_ms, rec.header.rate_hz), 0)
        out.append(ScoredRecording(rec, prob, alarms, events))
    return out


def source_evidence(recordings: list[Recording], scorer: Scorer, threshold: float, cf_ms: float,
                    grace_ms: float) -> tuple[list[float], list[Trace], int, int]:
    """Score held-out collisions; return (delays ms, traces of a few collisions, events, missed)."""
    delays: list[float] = []
    candidates: list[tuple[int, float | None]] = []
    scored = scored_events(recordings, scorer, threshold, cf_ms, grace_ms)
    for r, part in enumerate(scored):
        for e, delay in enumerate(part.delays_ms()):
            candidates.append((r * 1_000_000 + e, delay))
            if delay is not None:
                delays.append(delay)
    traces = []
    for k in _pick(candidates, detected=3, missed=2):
        r, e = divmod(candidates[k][0], 1_000_000)
        rec, prob, alarms, out = scored[r]
        name = f"{rec.header.serial}, {rec.header.tool_mass_kg:g} kg tool"
        traces.append(_trace(name, rec, prob, alarms, int(out.events.start[e]), int(out.first_alarm[e])))
    missed = sum(d is None for _, d in candidates)
    return delays, traces, len(candidates), missed


def free_motion_evidence(recordings: list[Recording], scorer: Scorer, threshold: float,
                         cf_ms: float) -> tuple[FalseAlarms, int]:
    """Score the target's held-out free motion; return its false-alarm timeline and the false-alarm count."""
    offset, alarm_at, peaks, starts = 0.0, [], [], []
    for rec in recordings:
        prob = scorer(rec)
        alarms = _alarms(prob, rec, threshold, cf_ms)
        rate = rec.header.rate_hz
        alarm_at += [offset + s / rate for s in runs_of(alarms, rec.segment_start).start]
        per_s = int(round(rate))
        n = len(prob) // per_s * per_s
        peaks += prob[:n].reshape(-1, per_s).max(axis=1).round(5).tolist() + (
            [round(float(prob[n:].max()), 5)] if n < len(prob) else [])
        starts.append(offset)
        offset += rec.duration_s
    return FalseAlarms(duration_s=offset, alarm_at_s=alarm_at, peak_probability_per_s=peaks,
                       segment_starts_s=starts), len(alarm_at)


def _check_hashes(recordings: list[Recording], expected: list[str], what: str) -> str | None:
    found = [content_hash(r) for r in recordings]
    if found != list(expected):
        return f"the {what} re-cut from the job's recordings does not match the hashes in job.json"
    return None


def collect_evidence(job_dir: Path, job: dict[str, Any], counts: dict[str, int]) -> Evidence:
    """Re-score the job's held-out data; `counts` holds the judged events, missed and false_positives."""
    loaded = load_scorer(job_dir)
    if loaded is None:
        return Evidence(available=False, note="the job folder holds neither model.onnx nor detector/")
    name, scorer = loaded
    try:
        target, source = held_out(job["spec"])
    except (OSError, ValueError) as exc:
        return Evidence(scorer=name, available=False, note=f"the held-out recordings cannot be read: {exc}")
    problem = (_check_hashes(target, job["hashes"]["target"]["holdout"], "target holdout")
               or _check_hashes(source, job["hashes"]["source"]["holdout"], "source holdout"))
    if problem:
        return Evidence(scorer=name, available=False, note=problem)
    gates, threshold = job["gates"], job["threshold"]
    try:
        delays, traces, events, missed = source_evidence(source, scorer, threshold, gates["cf_ms"], gates["grace_ms"])
        timeline, false_alarms = free_motion_evidence(target, scorer, threshold, gates["cf_ms"])
    except ValueError as exc:
        return Evidence(scorer=name, available=False, note=f"re-scoring the held-out recordings failed: {exc}")
    consistent = (events, missed, false_alarms) == (counts["events"], counts["missed"], counts["false_positives"])
    note = f"re-scored with the job's {'exported ONNX model' if name == 'onnx' else 'fine-tuned torch detector'}"
    if not consistent:
        note += (f"; the re-scored counts ({events} collisions, {missed} missed, {false_alarms} false alarms) "
                 f"differ from the judged ones ({counts['events']}, {counts['missed']}, {counts['false_positives']})")
    return Evidence(scorer=name, available=True, note=note, consistent=consistent, delays_ms=delays,
                    traces=traces, false_alarms=timeline)
