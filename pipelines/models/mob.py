"""The model-based detector: momentum observer + friction model, thresholds per joint (reference/003 eq. 18).

Lee et al.'s friction model, fitted per joint by least squares on free motion, with ε the
standstill speed and τ_h the torque the controller holds against (its sign: that of q̇_d when the
reference moves, else that of the position error q_d − q, the direction the position loop pushes):

    τ_f = τ_c sgn(τ_h)                       if |q̇| < ε and q̇_d = 0   (at rest)
          τ_s sgn(τ_h)                       if |q̇| < ε and q̇_d ≠ 0   (breaking away)
          τ_c sgn(q̇) + β1 q̇² + β2 q̇         if |q̇| ≥ ε               (moving)

The external torque estimate is τ_ext = τ_MOB − τ_f; an alarm is raised when any joint exceeds its
threshold. Three threshold policies: 'paper' (a fraction of the maximum training error per joint:
25 % on joints 1–3, 100 % on joints 4–6), 'ksigma' (k × the free-motion residual σ per joint,
k chosen on the training recordings for the best event F1) and 'budget', the default (k × σ with
the smallest k whose false alarms on the training recordings' free motion stay within
`fp_budget_per_h`): `pipelines.train.mob_fit`. On a real arm the maximum training error is set by a
few outliers (real M0609 with tool: 233 Nm on joint 2 where σ is 13 Nm), so the paper's fractions
land anywhere from 2σ to 20σ and its false alarms are not bounded (about 2 500 per hour there);
the event-F1 k trades false alarms for detections freely. The budget policy bounds them.

Standstill, where eq. 18 misses what static friction does: on the real M0609 sample the residual
at rest does not follow τ_c sgn(τ_h) (a free fit of that level gives 0–3.5 Nm where τ_c is 11–12
Nm), and with τ_c there the standstill residual is about five times noisier than in motion. So by
default the rest level is its own least-squares parameter τ_rest (`rest_level='coulomb'` restores
eq. 18 verbatim), and every threshold is kept separately for standstill (|q̇| < ε) and motion.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipelines.atomic import write_json_atomic
from pipelines.data.recording import N_JOINTS, Recording
from pipelines.dynamics.friction import FRICTION_TERMS, fit_friction, friction_regressors
from pipelines.models.base import Detector, DetectorError, register_detector

STATE_FILE = "mob_state.json"
STATE_FORMAT = 1
#: Probability at exactly the threshold; the evaluation contract alarms strictly above 0.99.
P_AT_THRESHOLD = 0.99
GROUPS = ("motion", "standstill")
Six = tuple[float, float, float, float, float, float]


class MOBConfig(BaseModel):
    """Configuration of the MOB + friction detector (speeds in rad/s, times in ms or s)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: Literal["paper", "ksigma", "budget"] = "budget"
    fp_budget_per_h: float = Field(default=30.0, gt=0, description="'budget': false alarms per free-motion hour")
    velocity_eps_rad_s: float = Field(default=0.01, gt=0, description="ε: |q̇| below it is standstill")
    reference_eps_rad_s: float = Field(default=1e-3, gt=0, description="|q̇_d| below it counts as q̇_d = 0")
    split_standstill: bool = Field(default=True, description="own thresholds at standstill and in motion")
    rest_level: Literal["coulomb", "fitted"] = Field(
        default="fitted", description="friction held at rest: its own fitted level, or τ_c as eq. 18")
    paper_fraction: Six = (0.25, 0.25, 0.25, 1.0, 1.0, 1.0)
    k_grid: tuple[float, ...] = tuple(float(k) for k in np.arange(2.0, 20.01, 0.5))
    onset_tolerance_ms: float = Field(default=200.0, ge=0, description="for choosing k: labels rise early")
    grace_ms: float = Field(default=50.0, ge=0)
    free_guard_s: float = Field(default=0.3, ge=0, description="margin around labelled collisions, not free")
    warmup_time_constants: float = Field(
        default=3.0, ge=0, description="observer settling after a segment start, in 1/k0: not fitted on")


@dataclass
class MOBState:
    """What fitting learns: friction [5, 6] (τ_c, τ_rest, τ_s, β1, β2); σ, max error, thresholds [2, 6]."""

    friction: np.ndarray
    sigma_nm: np.ndarray
    max_error_nm: np.ndarray
    thresholds_nm: np.ndarray
    k: float | None = None

    def to_json(self) -> dict[str, Any]:
        """Return the state as plain JSON (per group and term, six joint values each)."""
        def rows(array: np.ndarray, names: Sequence[str]) -> dict[str, list[float]]:
            return {name: [float(v) for v in array[i]] for i, name in enumerate(names)}
        return {"format": STATE_FORMAT, "friction": rows(self.friction, FRICTION_TERMS),
                "sigma_nm": rows(self.sigma_nm, GROUPS), "max_error_nm": rows(self.max_error_nm, GROUPS),
                "thresholds_nm": rows(self.thresholds_nm, GROUPS), "k": self.k}

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> MOBState:
        """Rebuild the state from `to_json` output; raise DetectorError when it is malformed."""
        if payload.get("format") != STATE_FORMAT:
            raise DetectorError(f"unknown MOB state format {payload.get('format')!r}; "
                                f"expected {STATE_FORMAT}")
        try:
            arrays = [np.array([payload[key][name] for name in names], dtype=float)
                      for key, names in (("friction", FRICTION_TERMS), ("sigma_nm", GROUPS),
                                         ("max_error_nm", GROUPS), ("thresholds_nm", GROUPS))]
        except (KeyError, TypeError, ValueError) as exc:
            raise DetectorError(f"malformed MOB state: {exc!r}") from None
        if any(a.shape[1:] != (N_JOINTS,) or not np.isfinite(a).all() for a in arrays):
            raise DetectorError("malformed MOB state: every entry needs six finite joint values")
        if np.any(arrays[3] <= 0):
            raise DetectorError("malformed MOB state: thresholds must be positive")
        friction, sigma_nm, max_error_nm, thresholds_nm = arrays
        k = payload.get("k")
        return cls(friction, sigma_nm, max_error_nm, thresholds_nm, k=None if k is None else float(k))


def _dilate(mask: np.ndarray, samples: int) -> np.ndarray:
    if samples <= 0 or not mask.any():
        return mask.copy()
    n = len(mask)
    csum = np.concatenate([[0], np.cumsum(mask, dtype=np.int64)])
    index = np.arange(n)
    lo, hi = np.maximum(index - samples, 0), np.minimum(index + samples + 1, n)
    return csum[hi] - csum[lo] > 0


@register_detector("mob")
class MOBFrictionDetector(Detector):
    """Momentum observer residual minus a fitted friction model, thresholded per joint (Lee et al.)."""

    def __init__(self, config: MOBConfig | None = None, state: MOBState | None = None) -> None:
        self.cfg = config or MOBConfig()
        self.state = state

    # --- signals ------------------------------------------------------------------------------

    def _regressors(self, recording: Recording) -> np.ndarray:
        q_err = recording.q_d.astype(np.float64) - recording.q
        return friction_regressors(recording.dq.astype(np.float64), recording.dq_d.astype(np.float64), q_err,
                                   self.cfg.velocity_eps_rad_s, self.cfg.reference_eps_rad_s)

    def _group(self, recording: Recording) -> np.ndarray:
        """Return the threshold group per sample and joint: 0 = motion, 1 = standstill."""
        if not self.cfg.split_standstill:
            return np.zeros(recording.dq.shape, dtype=np.intp)
        return (np.abs(recording.dq) < self.cfg.velocity_eps_rad_s).astype(np.intp)

    def _fitted(self) -> MOBState:
        if self.state is None:
            raise DetectorError("the MOB + friction detector is not fitted: call fit() or load it")
        return self.state

    def external_torque(self, recording: Recording) -> np.ndarray:
        """Return τ_ext = τ_MOB − τ_f [n, 6] in Nm (the residual the friction model does not explain)."""
        friction = np.einsum("njk,kj->nj", self._regressors(recording), self._fitted().friction)
        return recording.tau_mob.astype(np.float64) - friction

    def threshold_ratio(self, recording: Recording) -> np.ndarray:
        """Return max over joints of |τ_ext_j| / threshold_j per sample (> 1 means an alarm)."""
        thresholds = self._fitted().thresholds_nm
        limit = np.where(self._group(recording) == 1, thresholds[1], thresholds[0])
        return np.max(np.abs(self.external_torque(recording)) / limit, axis=1)

    def score(self, recording: Recording) -> np.ndarray:
        """Return p(collision) per sample: min(1, 0.99 · ratio), > 0.99 exactly when a joint exceeds.

        While the observer settles after a segment start (`warmup_mask`) the score is 0: its
        residual there is the observer's transient, not an external torque.
        """
        return probability_from_ratio(self.settled_ratio(recording), recording.segment_start)

    def settled_ratio(self, recording: Recording) -> np.ndarray:
        """`threshold_ratio`, 0 while the observer settles after a segment start (`warmup_mask`)."""
        return np.where(self.warmup_mask(recording), 0.0, self.threshold_ratio(recording))

    # --- fitting ------------------------------------------------------------------------------

    def warmup_mask(self, recording: Recording) -> np.ndarray:
        """Return True while the observer settles after each segment start (warm-up · 1/min k0 seconds);
        no alarm is judged there."""
        seconds = self.cfg.warmup_time_constants / min(recording.header.observer_gain)
        samples = max(1, int(np.ceil(seconds * recording.header.rate_hz)))
        index = np.arange(len(recording))
        starts = np.flatnonzero(segment_firsts(recording.segment_start))
        return index - starts[np.searchsorted(starts, index, "right") - 1] < samples

    def _free_samples(self, recording: Recording) -> np.ndarray:
        guard = int(round(self.cfg.free_guard_s * recording.header.rate_hz))
        return ~_dilate(np.asarray(recording.collision, dtype=bool), guard) & ~self.warmup_mask(recording)

    def fit_friction(self, recordings: Sequence[Recording]) -> dict[str, Any]:
        """Fit friction per joint on free motion, σ and max error per group, and the 'paper' thresholds.

        With the 'ksigma' and 'budget' policies the thresholds are σ until `set_k` (pipelines.train
        picks k on the training recordings with the evaluation contract).
        """
        if not recordings:
            raise DetectorError("fit needs at least one recording")
        free = [self._free_samples(r) for r in recordings]
        if sum(int(f.sum()) for f in free) < 10 * len(FRICTION_TERMS):
            raise DetectorError("too little free motion to fit the friction model")
        x = np.concatenate([self._regressors(r)[f] for r, f in zip(recordings, free, strict=True)])
        y = np.concatenate([r.tau_mob.astype(np.float64)[f] for r, f in zip(recordings, free, strict=True)])
        friction = fit_friction(y, x, self.cfg.rest_level)
        error = y - np.einsum("njk,kj->nj", x, friction)
        group = np.concatenate([self._group(r)[f] for r, f in zip(recordings, free, strict=True)])
        sigma, max_error = _group_stats(error, group)
        self.state = MOBState(friction, sigma, max_error, np.ones_like(sigma))
        if self.cfg.policy == "paper":
            self.state.thresholds_nm = np.maximum(max_error * np.asarray(self.cfg.paper_fraction)[None, :], 1e-6)
        else:
            self.set_k(1.0)
        return {"free_samples": int(len(y))}

    def set_k(self, k: float) -> None:
        """Set the 'ksigma' thresholds to k × σ per joint and group (Nm)."""
        state = self._fitted()
        state.k = float(k)
        state.thresholds_nm = np.maximum(state.k * state.sigma_nm, 1e-6)

    # --- persistence --------------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Return the fully resolved configuration (JSON-serializable)."""
        return self.cfg.model_dump(mode="json")

    def save_state(self, directory: Path) -> None:
        """Write friction parameters, σ, max errors and thresholds as JSON (atomically)."""
        write_json_atomic(Path(directory) / STATE_FILE, self._fitted().to_json())

    @classmethod
    def load_state(cls, directory: Path, config: dict[str, Any]) -> MOBFrictionDetector:
        """Rebuild a fitted detector from its config and mob_state.json."""
        try:
            cfg = MOBConfig.model_validate(config)
        except ValidationError as exc:
            raise DetectorError(f"{directory}: invalid MOB config: {exc.errors()[0]['msg']}") from None
        path = Path(directory) / STATE_FILE
        try:
            payload = json.loads(path.read_text())
        except FileNotFoundError:
            raise DetectorError(f"{directory}: no {STATE_FILE} (the detector was never fitted)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DetectorError(f"{path}: not JSON ({exc})") from None
        if not isinstance(payload, dict):
            raise DetectorError(f"{path}: malformed MOB state (not a JSON object)")
        return cls(cfg, MOBState.from_json(payload))


def _group_stats(error: np.ndarray, group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return σ and max |error| [2, 6] per group (a group without samples takes the overall value)."""
    sigma = np.empty((len(GROUPS), N_JOINTS))
    max_error = np.empty((len(GROUPS), N_JOINTS))
    for j in range(N_JOINTS):
        for g in range(len(GROUPS)):
            values = error[group[:, j] == g, j]
            values = values if len(values) >= 2 else error[:, j]
            sigma[g, j], max_error[g, j] = values.std(), np.abs(values).max()
    return sigma, max_error


def probability_from_ratio(ratio: np.ndarray, segment_start: np.ndarray) -> np.ndarray:
    """Map threshold ratios to float32 probabilities: min(1, 0.99 · ratio), 0 at each segment start.

    p > 0.99 holds exactly where ratio > 1, whether the 0.99 is compared in float32 or float64.
    """
    exceeded = ratio > 1.0
    p = np.minimum(1.0, P_AT_THRESHOLD * ratio).astype(np.float32)
    # float32(0.99) itself compares differently in float32 and float64: keep every value off it.
    below = np.nextafter(np.float32(P_AT_THRESHOLD), np.float32(0))
    above = np.nextafter(np.float32(P_AT_THRESHOLD), np.float32(1))
    p = np.where(exceeded, np.maximum(p, above), np.minimum(p, below)).astype(np.float32)
    p[segment_firsts(segment_start)] = 0.0
    return p


def segment_firsts(segment_start: np.ndarray) -> np.ndarray:
    """Return True at the first sample of every segment (sample 0 always starts one)."""
    firsts = np.asarray(segment_start, dtype=bool).copy()
    firsts[:1] = True
    return firsts
