"""The unit's runtime detector: momentum observer, window buffer and ONNX model, once per control tick.

Per tick (1 ms on the twin, 10 ms on the imported 100 Hz M0609 logs): the streaming momentum
observer turns the measured q, q̇ and motor torque into τ_MOB with the nominal model; the input
features of the model's version (Ver1–Ver4, float32 as a recording stores them) go into a ring
buffer that holds one window span (k − 40 … k at 1 kHz); the window k − 40, k − 30, …, k is gathered
into the input buffer bound to the onnxruntime session (one thread) and scored; the probability
is compared with the threshold in float32 and, optionally, held for the continuous filter's t_c.
No alarm is raised until a segment's first window is full. `replay` runs the same loop over a
recording, which is what makes the runtime comparable, alarm for alarm, with `fleet evaluate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipelines.data.recording import Recording
    from pipelines.dynamics.robot import RobotModel
    from pipelines.export.onnx_artifact import OnnxDetector

MODEL_FILE = "model.onnx"


class RuntimeInputError(ValueError):
    """A model, robot model or recording the runtime detector cannot run with, said in the field's words."""


@dataclass(frozen=True)
class RuntimeSettings:
    """How the detector runs: control rate (Hz), observer gain K0 (1/s), threshold, CF t_c (ms)."""

    rate_hz: float
    observer_gain: tuple[float, ...]
    threshold: float
    cf_ms: float


class RuntimeDetector:
    """Collision detection on a unit, one sample per `tick`; build with `from_installed`."""

    def __init__(self, detector: OnnxDetector, robot: RobotModel, settings: RuntimeSettings) -> None:
        from pipelines.dynamics.observer import MomentumObserver
        from pipelines.features import feature_names
        from pipelines.features.streaming import StreamingWindow

        self.detector = detector
        self.robot = robot
        self.settings = settings
        self.features = feature_names(detector.feature_version)
        self._check_window_shape()
        self.observer = MomentumObserver(robot, 1.0 / settings.rate_hz, np.asarray(settings.observer_gain))
        self.scorer = detector.window_scorer()
        self.windows = StreamingWindow(detector.feature_version, settings.rate_hz, out=self.scorer.window[0])
        self.span = self.windows.span
        self._threshold = np.float32(settings.threshold)
        self._cf_samples = _cf_samples(settings.cf_ms, settings.rate_hz)
        self.reset()

    @classmethod
    def from_installed(cls, model_dir: str | Path, robot: RobotModel, *, rate_hz: float | None = None,
                       observer_gain: float | tuple[float, ...] | None = None, cf: bool = True,
                       threshold: float | None = None) -> RuntimeDetector:
        """Load `model_dir/model.onnx` (an installed model's folder, or the file itself) for `robot`.

        `robot` is the unit's nominal model (URDF + declared tool). The rate defaults to the model's
        `rate_hz` metadata, else 1000 Hz; the gain to the model's `observer_gain` metadata, else
        the observer's default; threshold and CF t_c to the model's own (`cf=False`: no CF).
        """
        from pipelines.dynamics.observer import DEFAULT_GAIN
        from pipelines.dynamics.observer import observer_gain as as_gain
        from pipelines.export.onnx_artifact import OnnxArtifactError, load_onnx_detector

        path = Path(model_dir)
        path = path / MODEL_FILE if path.is_dir() else path
        try:
            detector = load_onnx_detector(path, threads=1)
        except OnnxArtifactError as exc:
            raise RuntimeInputError(str(exc)) from None
        meta = detector.metadata
        gain = observer_gain if observer_gain is not None else _metadata_gain(meta, DEFAULT_GAIN)
        settings = RuntimeSettings(
            rate_hz=float(rate_hz if rate_hz is not None else meta.get("rate_hz", 1000.0)),
            observer_gain=tuple(float(g) for g in as_gain(gain)),
            threshold=float(threshold if threshold is not None else detector.threshold),
            cf_ms=detector.cf_ms if cf else 0.0)
        return cls(detector, robot, settings)

    def _check_window_shape(self) -> None:
        expected = (6, 5 * len(self.features))
        if self.detector.window_shape != expected:
            raise RuntimeInputError(f"model window {list(self.detector.window_shape)} does not fit its feature "
                                    f"version {self.detector.feature_version} (expected {list(expected)})")

    def reset(self) -> None:
        """Start a new segment (start-up, a gap, an observer restart): no alarm until a window is full."""
        self.observer.reset()
        self.windows.reset()
        self._above = 0
        self.tau_mob = np.zeros(6)

    def tick(self, q: np.ndarray, qdot: np.ndarray, q_d: np.ndarray, qdot_d: np.ndarray,
             tau_m: np.ndarray) -> tuple[float, bool]:
        """Advance one control period with q, q_d (rad), q̇, q̇_d (rad/s), τ_m (Nm); return (P(collision), alarm).

        The signals (arrays of 6) are rounded to float32 first, as the unit's recorder stores them.
        """
        windows = self.windows
        windows.stage(q, qdot, q_d, qdot_d, tau_m)
        staged = windows.staged
        self.tau_mob = self.observer.update(staged[0], staged[1], staged[4])
        if not windows.push(self.tau_mob):
            return 0.0, False
        probability = self.scorer.score_bound()
        self._above = self._above + 1 if np.float32(probability) > self._threshold else 0
        return probability, self._above >= self._cf_samples

    def replay(self, recording: Recording) -> np.ndarray:
        """Run the tick loop over a recording (restarting at its segment starts); return alarms bool [n]."""
        return self.replay_trace(recording)[0]

    def replay_trace(self, recording: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Replay a recording; return alarms bool [n], P(collision) float32 [n] and τ_MOB [n, 6] (Nm)."""
        self._check_recording(recording)
        s = recording.signals
        n = len(recording)
        alarms, probability, tau_mob = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.float32), np.zeros((n, 6))
        starts = recording.segment_start
        self.reset()
        for k in range(n):
            if starts[k] and k:
                self.reset()
            probability[k], alarms[k] = self.tick(s["q"][k], s["dq"][k], s["q_d"][k], s["dq_d"][k], s["tau_m"][k])
            tau_mob[k] = self.tau_mob
        return alarms, probability, tau_mob

    def _check_recording(self, recording: Recording) -> None:
        header = recording.header
        problems = []
        if abs(header.rate_hz - self.settings.rate_hz) > 1e-9:
            problems.append(f"rate {header.rate_hz:g} Hz, the detector runs at {self.settings.rate_hz:g} Hz")
        if header.urdf_sha256 != self.robot.urdf_sha256:
            problems.append("another robot model (URDF sha256 differs from the nominal model's)")
        if abs(header.tool_mass_kg - self.robot.tool.mass_kg) > 1e-9:
            problems.append(f"tool of {header.tool_mass_kg:g} kg, the nominal model declares "
                            f"{self.robot.tool.mass_kg:g} kg")
        if not np.allclose(header.observer_gain, self.settings.observer_gain):
            problems.append(f"observer gain {list(header.observer_gain)} /s, the detector uses "
                            f"{list(self.settings.observer_gain)} /s")
        if problems:
            raise RuntimeInputError(f"recording of {header.serial} does not fit this detector: " + "; ".join(problems))


def _cf_samples(cf_ms: float, rate_hz: float) -> int:
    """Return the CF length t_c in samples (at least 1: a t_c of one sample or less is no filter)."""
    from pipelines.evaluate._checks import samples_from_ms

    dt_s = 1.0 / rate_hz
    return samples_from_ms(max(cf_ms, dt_s * 1e3), dt_s, "cf_ms", minimum=1)


def _metadata_gain(metadata: dict[str, str], default: float) -> float | tuple[float, ...]:
    """Return the observer gain the model's metadata names (`observer_gain`, a number or JSON list)."""
    import json

    raw = metadata.get("observer_gain")
    if raw is None:
        return default
    value = json.loads(raw)
    return tuple(value) if isinstance(value, list) else float(value)
