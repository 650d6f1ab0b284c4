"""Where a real collision label starts against where the joint torques respond to it.

The real logs' labels come from a hand-held switch that closes before the tool touches the arm: the
label rises ahead of any torque the collision puts on the joints. The *response* of an event is the
first sample, from 3 samples before the labelled onset on, at which the friction-compensated
observer residual τ_ext (MOB + friction, fitted on training free motion) of some joint departs by
more than k σ (its free-motion spread) from its mean over the 5 samples before that; the *lead* is
response − onset. A detection delay measured from the label includes the lead, which no causal
detector can remove; `align_labels` moves each label's start to its response (for training).

A first k σ crossing is also found at times when nothing touches the arm (model error in motion),
and how soon after the switch it comes depends on the observer's bandwidth (1/k0). `separability`
gives a measure that allows for both: the same deviation, read at *pseudo-onsets* in free motion
(a grid of times at least 1 s from every label), sets a chance level per lag, and an event counts
as separable at a lag once its deviation exceeds that level's 90th percentile. `with_observer_gain`
recomputes τ_MOB at another k0 to compare.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from pipelines.data.recording import Recording
from pipelines.dynamics.robot import RobotModel
from pipelines.evaluate import runs_of
from pipelines.models.mob import MOBConfig, MOBFrictionDetector

__all__ = ["RESPONSE_K", "SEPARABLE_AT_MS", "WINDOW_QUANTILES", "Separability", "align_labels", "fit_residual",
           "label_leads", "pseudo_onsets", "response_onsets", "separability", "with_observer_gain"]

RESPONSE_K = 3.0
#: Search the response from 3 samples before the labelled onset to this many after it.
MAX_LEAD_SAMPLES = 40
_BASE = (8, 3)
#: Lags after the switch (ms) at which `separability` reads the share of separable events.
SEPARABLE_AT_MS = (0, 50, 100, 150, 200, 300)
#: Pseudo-onsets: every this many samples of free motion at least PSEUDO_CLEAR_S from every label.
PSEUDO_STEP = 50
PSEUDO_CLEAR_S = 1.0
CHANCE_QUANTILE = 0.9
#: Quantiles of the pseudo-onsets' window maxima that `Separability.never_above` compares events with.
WINDOW_QUANTILES = (0.5, 0.9)


def fit_residual(train: Sequence[Recording]) -> MOBFrictionDetector:
    """Fit the friction model (and free-motion σ) on training recordings, for τ_ext."""
    from pipelines.train.mob_fit import fit_mob

    detector = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(detector, train)
    return detector


def _deviation(ext: np.ndarray, sigma: np.ndarray, start: int, stop: int) -> np.ndarray:
    """max over joints of |τ_ext − its mean over samples start−8 … start−4| / σ, from start − 3 to `stop`."""
    base = ext[start - _BASE[0]:start - _BASE[1]].mean(axis=0)
    return (np.abs(ext[start - _BASE[1]:stop] - base) / sigma).max(axis=1)


def _sigma(residual: MOBFrictionDetector) -> np.ndarray:
    state = residual.state
    assert state is not None
    return np.maximum(state.sigma_nm.min(axis=0), 1e-6)


def _label_runs(recording: Recording) -> tuple[np.ndarray, np.ndarray]:
    label = np.asarray(recording.collision, dtype=bool)
    whole = np.zeros(label.size, dtype=bool)
    whole[:1] = True
    runs = runs_of(label, whole)
    return runs.start, runs.stop


def response_onsets(recording: Recording, residual: MOBFrictionDetector,
                    k: float = RESPONSE_K) -> tuple[np.ndarray, np.ndarray]:
    """Return (labelled onsets, response samples) per labelled run of the file; −1 where none is found."""
    starts, stops = _label_runs(recording)
    ext, sigma = residual.external_torque(recording), _sigma(residual)
    response = np.full(starts.size, -1, dtype=np.int64)
    for i, (start, stop) in enumerate(zip(starts, stops, strict=True)):
        if start < _BASE[0]:
            continue
        hit = np.flatnonzero(_deviation(ext, sigma, start, min(stop, start + MAX_LEAD_SAMPLES)) > k)
        if hit.size:
            response[i] = start - _BASE[1] + hit[0]
    return starts, response


def pseudo_onsets(recording: Recording) -> np.ndarray:
    """Free-motion sample indices, every PSEUDO_STEP samples, at least PSEUDO_CLEAR_S from every label."""
    from pipelines.experiments.sim_to_real_data import free_motion_mask

    free = free_motion_mask(recording.collision, recording.header.rate_hz, PSEUDO_CLEAR_S, PSEUDO_CLEAR_S)
    grid = np.arange(_BASE[0], len(recording) - MAX_LEAD_SAMPLES, PSEUDO_STEP)
    return grid[free[grid]]


@dataclasses.dataclass(frozen=True)
class Separability:
    """Events against chance: per lag of SEPARABLE_AT_MS, the share of events above the chance level."""

    events: int
    pseudo_onsets: int
    #: Share of events whose deviation exceeds the CHANCE_QUANTILE of the pseudo-onsets' at that lag.
    separable: tuple[float, ...]
    #: Share of pseudo-onsets with a first k σ 'response' in the search window (response_onsets' rule).
    chance_response: float
    #: Per quantile of WINDOW_QUANTILES: share of events whose largest deviation in the whole window
    #: (−30 … +400 ms) stays at or below that quantile of the pseudo-onsets' largest deviations.
    never_above: tuple[float, ...]


def _curves(recording: Recording, ext: np.ndarray, sigma: np.ndarray, onsets: np.ndarray) -> list[np.ndarray]:
    span = MAX_LEAD_SAMPLES
    return [_deviation(ext, sigma, int(s), int(s) + span) for s in onsets
            if s >= _BASE[0] and s + span <= len(recording)]


def separability(recordings: Sequence[Recording], residual: MOBFrictionDetector,
                 k: float = RESPONSE_K) -> Separability:
    """Return how many events the residual tells from free motion at each lag after the switch."""
    sigma = _sigma(residual)
    events: list[np.ndarray] = []
    pseudo: list[np.ndarray] = []
    for rec in recordings:
        ext = residual.external_torque(rec)
        events += _curves(rec, ext, sigma, _label_runs(rec)[0])
        pseudo += _curves(rec, ext, sigma, pseudo_onsets(rec))
    if not events or not pseudo:
        raise ValueError("separability needs labelled events and free motion at least 1 s away from them")
    ev, ps = np.stack(events), np.stack(pseudo)
    dt_ms = 1e3 / recordings[0].header.rate_hz
    lags = [_BASE[1] + int(round(ms / dt_ms)) for ms in SEPARABLE_AT_MS]
    chance = np.quantile(ps[:, lags], CHANCE_QUANTILE, axis=0)
    share = (ev[:, lags] > chance).mean(axis=0)
    levels = np.quantile(ps.max(axis=1), WINDOW_QUANTILES)
    never = tuple(float((ev.max(axis=1) <= level).mean()) for level in levels)
    return Separability(events=len(ev), pseudo_onsets=len(ps), separable=tuple(float(v) for v in share),
                        chance_response=float((ps > k).any(axis=1).mean()), never_above=never)


def with_observer_gain(recordings: Sequence[Recording], robot: RobotModel, gain: float) -> list[Recording]:
    """The recordings with τ_MOB recomputed at k0 = `gain` (1/s), same rate and samples (`robot`: nominal model)."""
    from pipelines.data.resample import resample_recording

    return [resample_recording(r, robot, r.header.rate_hz, gain) for r in recordings]


def label_leads(recordings: Sequence[Recording], residual: MOBFrictionDetector) -> np.ndarray:
    """Return the lead response − onset in samples of every event whose response was found."""
    leads = []
    for rec in recordings:
        onset, response = response_onsets(rec, residual)
        leads.append((response - onset)[response >= 0])
    return np.concatenate(leads) if leads else np.empty(0, dtype=np.int64)


def align_labels(recording: Recording, residual: MOBFrictionDetector) -> Recording:
    """Return the recording with each label's start moved to its torque response (when one is found)."""
    label = np.asarray(recording.collision, dtype=bool).copy()
    onset, response = response_onsets(recording, residual)
    for start, resp in zip(onset, response, strict=True):
        if resp > start:
            label[start:resp] = False
        elif 0 <= resp < start:
            label[resp:start] = True
    return dataclasses.replace(recording, collision=label)
