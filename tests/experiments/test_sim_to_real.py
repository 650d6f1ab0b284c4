"""The real M0609 as a new unit: its free-motion upload, the evaluation on real logs, the command end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader
from pipelines.experiments.real_logs import import_split
from pipelines.experiments.sim_to_real import SimToRealError, SimToRealSettings
from pipelines.experiments.sim_to_real_data import (
    contact_events,
    free_motion_mask,
    free_motion_parts,
    real_free_motion,
    reference_lag,
)
from pipelines.experiments.sim_to_real_results import evaluate_real

REPO = Path(__file__).resolve().parents[2]


def _recording(label: np.ndarray, rate_hz: float = 100.0, scores: bool = False) -> Recording:
    n = len(label)
    header = RecordingHeader(serial="SN-S2R", robot_model="m0609", urdf_sha256="0" * 64, tool_mass_kg=5.0,
                             rate_hz=rate_hz, scenario="collision", source="import", observer_gain=(20.0,) * 6)
    signals = {s: np.zeros((n, 6), np.float32) for s in SIGNALS}
    start = np.zeros(n, bool)
    start[0] = True
    return Recording(header, np.arange(n) / rate_hz, signals, np.asarray(label, bool), start)


def _lagging_arm(lag_s: float, push_at: slice, push_rad: float, push_nm: float) -> Recording:
    """A 100 Hz recording whose arm follows a sine reference lag_s late and is pushed off it during `push_at`."""
    t = np.arange(3000) / 100.0
    label = np.zeros(len(t), bool)
    label[push_at] = True
    rec = _recording(label)
    q_d = np.sin(np.outer(t, [0.7, 1.1, 1.3, 0.5, 0.9, 1.7]))
    dq_d = np.cos(np.outer(t, [0.7, 1.1, 1.3, 0.5, 0.9, 1.7])) * [0.7, 1.1, 1.3, 0.5, 0.9, 1.7]
    rec.signals["q_d"][:], rec.signals["dq_d"][:] = q_d, dq_d
    q = q_d - lag_s * dq_d
    q[push_at] -= push_rad
    rec.signals["q"][:] = q
    rec.signals["dq"][:] = dq_d
    rec.signals["tau_mob"][push_at] = push_nm
    return rec


def test_the_drive_lag_and_the_push_left_over_are_measured():
    rec = _lagging_arm(0.0055, slice(1000, 1050), 4e-4, 30.0)
    drive = reference_lag([rec])
    assert drive.lag_s == pytest.approx([0.0055] * 6, abs=2e-5)
    assert drive.p95_collision_rad == pytest.approx([4e-4] * 6, rel=0.05)
    assert max(drive.p95_free_rad) < 2e-5
    assert reference_lag([_lagging_arm(0.0, slice(0, 0), 0.0, 0.0)]).p95_collision_rad is None


def test_contact_events_count_runs_and_take_each_runs_peak():
    rec = _lagging_arm(0.0, slice(1000, 1050), 0.0, 30.0)
    rec.collision[2000:2020] = True
    rec.signals["tau_mob"][2000:2020] = 10.0
    events = contact_events([rec])
    assert events is not None
    assert events.per_minute == pytest.approx(2 / 0.5)
    assert events.median_s == pytest.approx(0.35)
    assert events.peak_median_nm[0] == pytest.approx(20.0, rel=0.05)  # median of the 30 and 10 Nm peaks
    assert contact_events([_lagging_arm(0.0, slice(0, 0), 0.0, 0.0)]) is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=400), st.integers(0, 30), st.integers(0, 60))
def test_free_motion_never_keeps_a_labelled_or_a_margin_sample(label, before, after):
    label = np.asarray(label, bool)
    keep = free_motion_mask(label, 100.0, before / 100.0, after / 100.0)
    for i in np.flatnonzero(keep):
        assert not label[max(0, i - after): i + before + 1].any()
    parts = free_motion_parts(_recording(label), before / 100.0, after / 100.0, min_s=0.05)
    kept_total = sum(len(p) for p in parts)
    assert kept_total <= keep.sum()
    assert all(len(p) >= 5 and not p.collision.any() and p.segment_start[0] for p in parts)


def test_free_stretches_are_the_gaps_between_events_less_the_margins():
    label = np.zeros(1000, bool)
    label[300:350] = True  # one 0.5 s event
    parts = free_motion_parts(_recording(label), before_s=0.2, after_s=0.5, min_s=1.0)
    assert [(p.t[0], p.t[-1]) for p in parts] == [(0.0, 2.79), (4.0, 9.99)]


def test_an_event_cut_by_an_observer_restart_counts_once():
    label = np.zeros(3000, bool)
    label[1000:1060] = True
    rec = _recording(label)
    rec.segment_start[1030] = True  # a seg_break inside the labelled run
    p = np.zeros(3000)
    p[1002:1010] = 1.0
    m = evaluate_real([p], [rec], budget=None)
    assert (m.events, m.missed, m.dd_median_ms) == (1, 0, 20.0)
    assert m.fpn_per_hour == 0.0 and m.at_budget is None


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The experiment's work folder, shared by this module's tests (the real logs import into work/real once)."""
    return tmp_path_factory.mktemp("work")


@pytest.fixture(scope="module")
def real_train(shared_dir, work):
    return import_split(shared_dir, "train", work / "real")


@pytest.mark.real_data
def test_the_real_upload_is_free_motion_only_with_margins(real_train):
    upload = real_free_motion(real_train)
    assert not any(p.collision.any() for p in upload)
    joint_free = [p for p in upload if p.header.session == "joint_free_log3"]
    assert len(joint_free) == 1 and len(joint_free[0]) == len(real_train[-1])
    for rec in real_train[:6]:
        keep = free_motion_mask(rec.collision, 100.0)
        kept = sum(len(p) for p in upload if p.header.session == rec.header.session)
        assert 0 < kept <= keep.sum()
    minutes = sum(p.duration_s for p in upload) / 60
    assert 8.0 < minutes < 12.0


TINY_FLEET = """
fleet_seed = 5
robot = "m0609"
scale = 1.0
max_part_minutes = 10.0

[twin.robot]
tool_com_m = [0.0003, -0.1834, -0.0026]

[[units]]
serial = "M0609-TINY-1"
role = "source"

[[sessions]]
split = "train"
scenario = "free_motion"
roles = ["source"]
tools_kg = [5.0]
minutes = 0.25

[[sessions]]
split = "train"
scenario = "collision_session"
roles = ["source"]
tools_kg = [5.0]
minutes = 0.5
"""


@pytest.mark.real_data
def test_the_command_on_a_tiny_twin_renders_the_table(shared_dir, work, real_train, tmp_path):
    fleet = tmp_path / "tiny.toml"
    fleet.write_text(textwrap.dedent(TINY_FLEET))
    calibrated = tmp_path / "tiny_calibrated.toml"
    calibrated.write_text(textwrap.dedent(TINY_FLEET).replace("robot =", 'label = "with a lag"\nrobot =', 1).replace(
        "[[units]]", "[twin.controller]\nreference_lag_s = 0.005\n\n[[units]]", 1))
    out = tmp_path / "page" / "transfer.md"
    out.parent.mkdir()
    (out.parent / "transfer.notes.md").write_text("## Notes\n\nhand-written findings\n")
    env = dict(os.environ, PYTHONPATH=str(REPO), FLEET_SHARED=str(shared_dir))
    cmd = [sys.executable, "-m", "fleet.cli", "experiment", "sim-to-real", "--seeds", "4", "--out", str(out),
           "--work", str(work), "--fleet-config", str(fleet), "--calibrated-config", str(calibrated),
           "--diagnostic-input", "ver3", "--diagnostic-config", str(calibrated),
           "--baseline-epochs", "1", "--finetune-epochs", "1"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    page = out.read_text()
    result = json.loads(out.with_suffix(".json").read_text())
    tag = " (twin with a lag)"
    ver3, ver3_lag = " (ver3: no tracking-error input)", " (ver3: no tracking-error input, twin with a lag)"
    assert [r["recipe"] for r in result["rows"]] == ["direct", "finetuned", "finetuned-real-collisions", "real",
                                                     f"direct{tag}", f"finetuned{tag}", f"direct{ver3}",
                                                     f"finetuned{ver3}", f"direct{ver3_lag}", f"finetuned{ver3_lag}"]
    assert f"| direct transfer of the twin baseline{tag} | 4 | " in page
    assert f"| twin M0609-TINY-1{tag} |" in page
    drive = page[page.index("## The drive and the contacts"):]
    assert f"| twin M0609-TINY-1{tag} | " in drive and "| real tool5kg_log1 | 5." in drive  # the real 5.5 ms lag
    assert all(r["real"]["events"] == 277 and r["seed"] == 4 for r in result["rows"])
    assert "| direct transfer of the twin baseline | 4 | " in page
    assert "onset tolerance 200 ms" in page and "hand-written findings" in page
    assert "--seeds 4" in result["provenance"]["command"]
    assert f"--calibrated-config {calibrated}" in result["provenance"]["command"]
    assert set(result["provenance"]["real_files"]) >= {"tool5kg_log7.csv.gz", "joint_free_log3.csv.gz"}
    (out.parent / "transfer.notes.md").unlink()
    again = subprocess.run([*cmd, "--render-only"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0, again.stderr
    assert "hand-written findings" not in out.read_text()


def test_a_diagnostic_fleet_without_a_diagnostic_input_is_refused(tmp_path):
    fleet = tmp_path / "f.toml"
    settings = SimToRealSettings(shared=tmp_path, out=tmp_path / "x.md", work=tmp_path, fleet_config=fleet,
                                 diagnostic_configs=(fleet,))
    with pytest.raises(SimToRealError, match="--diagnostic-config needs at least one --diagnostic-input"):
        settings.check()


def test_render_only_without_a_result_names_the_missing_file(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    done = subprocess.run([sys.executable, "-m", "fleet.cli", "experiment", "sim-to-real", "--render-only", "--out",
                           str(tmp_path / "x.md")], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "x.json: no sim-to-real result to render" in done.stdout + done.stderr
