"""The runtime detector against the offline path: same alarms as `fleet evaluate`, same τ_MOB as the recording."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from fleet.agent.runtime import RuntimeDetector, RuntimeInputError
from pipelines.data.recording import Recording
from pipelines.dynamics.robot import RobotModel, Tool
from pipelines.evaluate import alarms_from_probability
from pipelines.export import export_detector, load_onnx_detector, score_recording_onnx

TOOL_KG = 2.0


@dataclass
class Trained:
    recording: Recording
    robot: RobotModel
    model: Path
    threshold: float


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Trained:
    """A short twin collision session and a small MNN trained on it for a few epochs, exported to ONNX."""
    from pipelines.sim import Session, simulate, twin_config
    from pipelines.sim.runner import nominal_model
    from pipelines.train import train_detector

    twin = twin_config("ur5")
    recording = simulate(twin, Session("RT-1", 3, "collision_session", TOOL_KG, 12.0, session="rt"))
    assert recording.collision.any()
    detector = train_detector("mnn", "ver4", [recording], max_epochs=4, seed=0, num_threads=1, batch_size=256)
    offline = detector.score(recording)
    threshold = float(np.quantile(offline[~recording.collision], 0.97))  # a few false alarms, most contacts
    path = export_detector(detector, tmp_path_factory.mktemp("rt") / "model.onnx", [recording], model_version="t",
                           threshold=threshold, cf_ms=3, training_data_sha256=[])
    return Trained(recording, nominal_model(twin, Tool(TOOL_KG, twin.robot.tool_com_m)), path, threshold)


def _offline_alarms(model: Path, recording: Recording, cf_ms: float) -> tuple[np.ndarray, np.ndarray]:
    """What `fleet evaluate` computes for an ONNX model: scores per sample, then threshold and CF."""
    detector = load_onnx_detector(model)
    probability = score_recording_onnx(detector, recording)
    alarms = alarms_from_probability(probability, detector.threshold, max(cf_ms, 1.0 / recording.header.rate_hz * 1e3),
                                     1.0 / recording.header.rate_hz, recording.segment_start)
    return alarms, probability


@pytest.mark.parametrize("cf", [True, False])
def test_replayed_alarms_equal_the_offline_evaluation(trained, cf):
    runtime = RuntimeDetector.from_installed(trained.model.parent, trained.robot, cf=cf)
    alarms, probability, tau_mob = runtime.replay_trace(trained.recording)
    expected, expected_p = _offline_alarms(trained.model, trained.recording, 3.0 if cf else 0.0)
    assert 0 < expected.sum() < len(expected) // 4, "the parity must be about real alarms"
    assert expected[trained.recording.collision].any()
    assert np.array_equal(alarms, expected), f"{np.count_nonzero(alarms != expected)} samples differ"
    assert np.max(np.abs(probability - expected_p)) < 1e-5
    assert not alarms[:runtime.span].any() and not probability[:runtime.span].any()


def test_online_tau_mob_equals_the_recordings_column(trained):
    runtime = RuntimeDetector.from_installed(trained.model, trained.robot)
    _, _, tau_mob = runtime.replay_trace(trained.recording)
    column = trained.recording.signals["tau_mob"].astype(np.float64)
    scale = np.abs(column).max(axis=0)
    assert np.all(np.abs(tau_mob - column).max(axis=0) <= 1e-4 * scale + 1e-4), "τ_MOB off by more than 1e-4 Nm·scale"


def test_a_segment_start_restarts_the_observer_and_the_window(trained):
    """After a gap the observer starts again from r = 0 and no alarm comes before the first full window."""
    from pipelines.sim.mob import batch_momentum_observer

    rec = trained.recording
    starts = rec.segment_start.copy()
    cut = len(rec) // 2
    starts[cut] = True
    s = {k: v.astype(np.float64) for k, v in rec.signals.items()}
    tau_mob = batch_momentum_observer(trained.robot, s["q"], s["dq"], s["tau_m"], 1.0 / rec.header.rate_hz,
                                      rec.header.observer_gain, starts).astype(np.float32)
    restarted = replace(rec, segment_start=starts, signals={**rec.signals, "tau_mob": tau_mob})
    runtime = RuntimeDetector.from_installed(trained.model, trained.robot)
    alarms, probability, online = runtime.replay_trace(restarted)
    assert np.array_equal(alarms, _offline_alarms(trained.model, restarted, 3.0)[0])
    assert np.all(online[cut] == 0) and not probability[cut:cut + runtime.span].any()
    assert np.max(np.abs(online - tau_mob)) < 1e-3


def test_tick_by_tick_matches_replay(trained):
    rec = trained.recording
    runtime = RuntimeDetector.from_installed(trained.model, trained.robot)
    replayed = runtime.replay(rec)
    runtime.reset()
    s = rec.signals
    ticked = [runtime.tick(s["q"][k], s["dq"][k], s["q_d"][k], s["dq_d"][k], s["tau_m"][k])[1] for k in range(len(rec))]
    assert np.array_equal(np.array(ticked), replayed)


def test_a_recording_that_does_not_fit_the_detector_is_refused(trained):
    from pipelines.sim import twin_config
    from pipelines.sim.runner import nominal_model

    twin = twin_config("ur5")
    no_tool = RuntimeDetector.from_installed(trained.model, nominal_model(twin, Tool(0.0, twin.robot.tool_com_m)))
    with pytest.raises(RuntimeInputError, match="tool of 2 kg, the nominal model declares 0 kg"):
        no_tool.replay(trained.recording)
    slow = RuntimeDetector.from_installed(trained.model, trained.robot, rate_hz=100.0)
    with pytest.raises(RuntimeInputError, match="rate 1000 Hz, the detector runs at 100 Hz"):
        slow.replay(trained.recording)


def test_a_file_that_is_not_a_model_is_refused(tmp_path, trained):
    bad = tmp_path / "model.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(RuntimeInputError, match="not a readable ONNX file"):
        RuntimeDetector.from_installed(tmp_path, trained.robot)


def test_a_model_installed_from_a_signed_offer_runs_on_the_unit(trained, tmp_path):
    """The installer's folder is what the runtime loads: offer → verify → install → detect."""
    from fleet.agent.installer import ModelInstaller
    from registry.api import Registry

    with Registry.open_home(tmp_path / "home") as registry:
        registry.keygen(actor="test")
        manifest = registry.publish(trained.model, name="unit/RT-1", kind="unit", serial="RT-1", actor="test")
        installer = ModelInstaller(tmp_path / "unit", registry.keys.trusted_keys(), serial="RT-1")
        installed = installer.install(trained.model.read_bytes(), manifest.model_dump_json())
    runtime = RuntimeDetector.from_installed(installer.current().model_dir, trained.robot)
    assert installed.version == 1 and runtime.settings.threshold == trained.threshold
    assert np.array_equal(runtime.replay(trained.recording), _offline_alarms(trained.model, trained.recording, 3.0)[0])


@pytest.mark.real_data
def test_replay_parity_on_the_real_m0609_log_at_100_hz(m0609_sample, tmp_path):
    """The imported 100 Hz logs: windows of 5 consecutive samples, τ_MOB from the import's nominal model."""
    from pipelines.data.importer import import_log, load_import_map
    from pipelines.dynamics.robot import load_robot
    from pipelines.train import train_detector

    imap = load_import_map(Path(__file__).resolve().parents[2] / "deploy" / "import_maps" / "doosan_m0609.toml")
    urdf = m0609_sample / "m0609.urdf"
    rec = import_log(m0609_sample / "random_collision_log4.csv", imap, urdf)
    unit = imap.unit
    robot = load_robot(urdf, rotor_inertia=unit.rotor_inertia, tool=Tool(unit.tool_mass_kg, unit.tool_com_m))
    detector = train_detector("mnn", "ver4", [rec], max_epochs=3, seed=0, num_threads=1, batch_size=256)
    threshold = float(np.quantile(detector.score(rec)[~rec.collision], 0.97))
    model = export_detector(detector, tmp_path / "model.onnx", [rec], model_version="t", threshold=threshold,
                            cf_ms=30, training_data_sha256=[])
    runtime = RuntimeDetector.from_installed(model, robot, rate_hz=rec.header.rate_hz,
                                             observer_gain=rec.header.observer_gain)
    alarms, _, tau_mob = runtime.replay_trace(rec)
    expected = _offline_alarms(model, rec, 30.0)[0]
    assert runtime.span == 4 and expected.any()
    assert np.array_equal(alarms, expected), f"{np.count_nonzero(alarms != expected)} samples differ"
    column = rec.signals["tau_mob"].astype(np.float64)
    assert np.all(np.abs(tau_mob - column).max(axis=0) <= 1e-4 * np.abs(column).max(axis=0) + 1e-4)
