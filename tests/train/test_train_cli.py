import json

import numpy as np
from train_fixtures import synthetic_recording
from typer.testing import CliRunner

from fleet.cli import app
from pipelines.data.recording import write_recording
from pipelines.models import load_detector

runner = CliRunner()


def test_fleet_train_writes_a_loadable_detector(tmp_path):
    rec = synthetic_recording(seconds=6.0, events=4)
    path = write_recording(rec, tmp_path / "rec.parquet")
    other = write_recording(synthetic_recording(seconds=3.0, events=2, seed=5), tmp_path / "rec2.parquet")
    result = runner.invoke(app, ["train", "--detector", "mnn", "--input", "ver3", "--data", str(path),
                                 str(other), "--out", str(tmp_path / "model"), "--max-epochs", "2",
                                 "--seed", "3", "--batch-size", "64", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "trained mnn" in result.output and "2 epochs" in result.output
    det = load_detector(tmp_path / "model")
    assert det.input_version == "ver3" and det.seed == 3
    resolved = json.loads((tmp_path / "model" / "train_config.json").read_text())
    assert [d["samples"] for d in resolved["data"]] == [6000, 3000]
    training = resolved["config"]["training"]
    assert training["config"]["val_fraction"] == 0.0 and training["val_windows"] == 0  # every window trains
    p = det.score(rec)
    assert p.shape == (len(rec),) and np.isfinite(p).all()


def test_fleet_train_refuses_bad_input_clearly(tmp_path):
    result = runner.invoke(app, ["train", "--detector", "svm", "--data", "x.parquet", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "unknown detector 'svm'" in result.output
    result = runner.invoke(app, ["train", "--data", str(tmp_path / "absent.parquet"), "--out", str(tmp_path)])
    assert result.exit_code == 2 and "no such recording file" in result.output
    path = write_recording(synthetic_recording(seconds=2.0), tmp_path / "r.parquet")
    result = runner.invoke(app, ["train", "--input", "ver7", "--data", str(path),
                                 "--out", str(tmp_path / "m")])
    assert result.exit_code == 2 and "unknown input version 'ver7'" in result.output


def test_fleet_train_mob_goes_through_the_registry(tmp_path):
    path = write_recording(synthetic_recording(seconds=10.0), tmp_path / "rec.parquet")
    result = runner.invoke(app, ["train", "--detector", "mob", "--data", str(path),
                                 "--out", str(tmp_path / "mob")])
    assert result.exit_code == 0, result.output
    det = load_detector(tmp_path / "mob")
    assert det.type_name == "mob"
    assert (tmp_path / "mob" / "train_config.json").is_file()
    assert det.cfg.policy == "budget" and det.cfg.fp_budget_per_h == 30.0  # the default holds an FP budget
    assert det.state.k is not None


def test_fleet_train_mob_takes_a_policy_and_refuses_an_unknown_one(tmp_path):
    path = write_recording(synthetic_recording(seconds=10.0), tmp_path / "rec.parquet")
    result = runner.invoke(app, ["train", "--detector", "mob", "--mob-policy", "paper", "--data", str(path),
                                 "--out", str(tmp_path / "mob")])
    assert result.exit_code == 0, result.output
    assert load_detector(tmp_path / "mob").cfg.policy == "paper"
    result = runner.invoke(app, ["train", "--detector", "mob", "--mob-policy", "magic", "--data", str(path),
                                 "--out", str(tmp_path / "mob2")])
    assert result.exit_code == 2 and "unknown policy 'magic'" in result.output


def test_fleet_train_mob_says_what_its_thresholds_detect_and_warns_when_it_is_little(tmp_path):
    clear = write_recording(synthetic_recording(seconds=20.0, bump_nm=6.0), tmp_path / "clear.parquet")
    result = runner.invoke(app, ["train", "--detector", "mob", "--data", str(clear), "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    seen = json.loads((tmp_path / "a" / "train_config.json").read_text())["training_detection"]
    assert seen["events"] >= 10 and seen["detected"] >= seen["events"] / 2  # 12 bumps, two may overlap
    assert f"detect {seen['detected']} of {seen['events']} collisions" in result.output
    assert "warning" not in result.output
    faint = write_recording(synthetic_recording(seconds=20.0, bump_nm=0.05), tmp_path / "faint.parquet")
    result = runner.invoke(app, ["train", "--detector", "mob", "--data", str(faint), "--out", str(tmp_path / "b")])
    assert result.exit_code == 0, result.output  # a fit that works as specified, but is no use: said, not refused
    seen = json.loads((tmp_path / "b" / "train_config.json").read_text())["training_detection"]
    assert seen["detected"] < seen["events"] / 2 and "warning: the MOB detector misses most" in result.output
