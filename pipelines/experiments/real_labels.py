"""Where a real collision label starts against where the joint torques respond to it.

The real logs' labels come from a hand-held switch that closes before the tool touches the arm: the
label rises ahead of any torque the collision puts on the joints. The *response* of an event is the
first sample, from 3 samples before the labelled onset on, at which the friction-compensated
observer residual τ_ext (MOB + friction, fitted on training free motion) of some joint departs by
more than k σ (its free-motion spread) from its mean over the 5 samples before that; the *lead* is
response − onset. A detection delay measured from the label includes the lead, which no causal
detector can remove; `align_labels` moves each label's start to its response (for training).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from pipelines.data.recording import Recording
from pipelines.evaluate import runs_of
from pipelines.models.mob import MOBConfig, MOBFrictionDetector

__all__ = ["RESPONSE_K", "align_labels", "fit_residual", "label_leads", "response_onsets"]

RESPONSE_K = 3.0
#: Search the response from 3 samples before the labelled onset to this many after it.
MAX_LEAD_SAMPLES = 40
_BASE = (8, 3)


def fit_residual(train: Sequence[Recording]) -> MOBFrictionDetector:
    """Fit the friction model (and free-motion σ) on training recordings, for τ_ext."""
    from pipelines.train.mob_fit import fit_mob

    detector = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(detector, train)
    return detector


def response_onsets(recording: Recording, residual: MOBFrictionDetector,
                    k: float = RESPONSE_K) -> tuple[np.ndarray, np.ndarray]:
    """Return (labelled onsets, response samples) per labelled run of the file; −1 where none is found."""
    label = np.asarray(recording.collision, dtype=bool)
    whole = np.zeros(label.size, dtype=bool)
    whole[:1] = True
    runs = runs_of(label, whole)
    ext = residual.external_torque(recording)
    state = residual.state
    assert state is not None
    sigma = np.maximum(state.sigma_nm.min(axis=0), 1e-6)
    response = np.full(runs.size, -1, dtype=np.int64)
    for i, (start, stop) in enumerate(zip(runs.start, runs.stop, strict=True)):
        if start < _BASE[0]:
            continue
        base = ext[start - _BASE[0]:start - _BASE[1]].mean(axis=0)
        first = start - _BASE[1]
        dev = (np.abs(ext[first:min(stop, start + MAX_LEAD_SAMPLES)] - base) / sigma).max(axis=1)
        hit = np.flatnonzero(dev > k)
        if hit.size:
            response[i] = first + hit[0]
    return runs.start, response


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
