"""Every mistake a user can make on the `fleet` command line: one line on stderr naming the input, exit 2.

Each case drives the real CLI (typer's CliRunner, in process) on real files: a twin recording, a
trained MOB detector, a saved MNN detector whose files are then broken on purpose.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fleet.cli import app

runner = CliRunner()
MAP = Path(__file__).resolve().parents[2] / "deploy" / "import_maps" / "doosan_m0609.toml"
CSV_COLUMNS = ["t", *(f"{s}{j}" for s in ("q", "qdot", "q_d", "qdot_d", "cur") for j in range(1, 7)),
               "label", "seg_break"]


@dataclass(frozen=True)
class Files:
    """Real inputs the cases start from."""

    root: Path
    free: Path  # 3 s of UR5 twin free motion at 1 kHz
    slow: Path  # the same, every 10th sample, declared a 100 Hz M0609 recording
    mob: Path  # a MOB detector trained on `free`
    mnn: Path  # an untrained MNN detector with a scaler, saved as `fleet train` saves one


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Files:
    from pipelines.data.recording import Recording, write_recording
    from pipelines.features import MinMaxScaler, n_features
    from pipelines.models import detector_types
    from pipelines.sim.config import twin_config
    from pipelines.sim.runner import Session, simulate
    from pipelines.train import train_detector

    root = tmp_path_factory.mktemp("cli")
    rec = simulate(twin_config("ur5", None), Session("CLI-1", 0, "free_motion", 0.0, 3.0))
    write_recording(rec, root / "free.parquet")
    slow = Recording(header=rec.header.model_copy(update={"rate_hz": 100.0, "robot_model": "m0609"}),
                     t=rec.t[::10], signals={k: v[::10] for k, v in rec.signals.items()},
                     collision=rec.collision[::10], segment_start=rec.segment_start[::10])
    write_recording(slow, root / "slow.parquet")
    train_detector("mob", "ver4", [root / "free.parquet"], root / "mob")
    mnn = detector_types()["mnn"]("ver4", seed=0)
    f = n_features("ver4")
    mnn.scaler = MinMaxScaler("ver4", np.full((6, f), -1.0), np.full((6, f), 1.0))
    mnn.save(root / "mnn")
    return Files(root, root / "free.parquet", root / "slow.parquet", root / "mob", root / "mnn")


def _broken_copy(files: Files, name: str, file: str, text: str) -> Path:
    copy = files.root / name
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(files.mnn, copy)
    (copy / file).write_text(text)
    return copy


def _csv(path: Path, rows: int) -> Path:
    lines = [",".join(CSV_COLUMNS)]
    lines += [",".join([f"{0.01 * i:.2f}", *["0"] * (len(CSV_COLUMNS) - 1)]) for i in range(rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _finetune(files: Files, out: Path, *extra: str) -> list[str]:
    return ["finetune", "--baseline", str(files.root / "no-such-baseline"), "--target", str(files.free),
            "--source-collisions", str(files.free), "--out", str(out), *extra]


# each case: (id, argv builder, words the one error line must contain)
CASES = [
    ("sim-minutes-nan", lambda f: ["sim", "unit", "--serial", "U1", "--minutes", "nan",
                                   "--out", str(f.root / "x.parquet")], ["--minutes", "finite number > 0", "nan"]),
    ("sim-serial-empty", lambda f: ["sim", "unit", "--serial", "", "--out", str(f.root / "x.parquet")],
     ["--serial", "must not be empty"]),
    ("detector-json-broken", lambda f: ["evaluate", "--model", str(_broken_copy(f, "d1", "detector.json", "{not json")),
                                        str(f.free)], ["detector.json", "not a readable detector file", "fleet train"]),
    ("detector-json-no-config", lambda f: ["evaluate", "--model",
                                           str(_broken_copy(f, "d2", "detector.json", '{"type": "mnn"}')),
                                           str(f.free)], ["detector.json", "'config'", "fleet train"]),
    ("detector-json-config-lacks-key", lambda f: ["evaluate", "--model",
                                                  str(_broken_copy(f, "d3", "detector.json",
                                                                   '{"type": "mnn", "config": {"network": "mnn"}}')),
                                                  str(f.free)], ["detector.json", "lacks 'input_version'"]),
    ("scaler-json-broken", lambda f: ["evaluate", "--model", str(_broken_copy(f, "s1", "scaler.json", "[1, 2")),
                                      str(f.free)], ["scaler.json", "not valid JSON", "fleet train"]),
    ("scaler-json-wrong-shape", lambda f: ["evaluate", "--model", str(_broken_copy(
        f, "s2", "scaler.json", json.dumps({"format": 1, "input_version": "ver4", "minimum": [1], "maximum": [2]}))),
        str(f.free)], ["scaler.json", "shape"]),
    ("finetune-ratio-text", lambda f: _finetune(f, f.root / "ft1", "--collision-ratio", "abc"),
     ["--collision-ratio", "'auto' or a number", "'abc'"]),
    ("finetune-ratio-above-1", lambda f: _finetune(f, f.root / "ft2", "--collision-ratio", "1.5"),
     ["--collision-ratio", "in [0, 1]", "1.5"]),
    ("import-missing-urdf", lambda f: ["import", str(_csv(f.root / "three.csv", 3)), str(f.root / "x.parquet"),
                                       "--map", str(MAP), "--urdf", str(f.root / "none.urdf")],
     ["no URDF file at", "none.urdf", "an existing .urdf file or a built-in robot name: ur5"]),
    ("import-header-only-csv", lambda f: ["import", str(_csv(f.root / "header.csv", 0)), str(f.root / "x.parquet"),
                                          "--map", str(MAP), "--urdf", "ur5"],
     ["header.csv", "no data rows", "at least 2 samples"]),
    ("evaluate-cf-negative", lambda f: ["evaluate", "--model", str(f.mob), str(f.free), "--cf-ms", "-5"],
     ["--cf-ms", "≥ 0", "-5"]),
    ("evaluate-grace-negative", lambda f: ["evaluate", "--model", str(f.mob), str(f.free), "--grace-ms", "-10"],
     ["--grace-ms", "≥ 0", "-10"]),
    ("evaluate-threshold-above-1", lambda f: ["evaluate", "--model", str(f.mob), str(f.free), "--threshold", "2"],
     ["--threshold", "in (0, 1]"]),
    ("unknown-option", lambda f: ["registry", "list", "--bogus"], ["No such option: --bogus", "--help"]),
]


@pytest.mark.parametrize(("argv", "words"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_user_error_is_one_line_naming_the_input_and_exit_2(files: Files, argv, words: list[str]) -> None:
    result = runner.invoke(app, argv(files), prog_name="fleet")
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0]
    assert "PosixPath" not in lines[0]


def test_a_failed_job_leaves_no_output_folder(files: Files) -> None:
    out = files.root / "failed-job"
    result = runner.invoke(app, _finetune(files, out), prog_name="fleet")
    assert result.exit_code == 2, result.output
    assert str(files.root / "no-such-baseline") in result.stderr
    assert not out.exists()


def test_a_failed_job_keeps_a_folder_that_existed(files: Files) -> None:
    out = files.root / "kept"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    result = runner.invoke(app, _finetune(files, out), prog_name="fleet")
    assert result.exit_code == 2
    assert (out / "notes.txt").read_text() == "mine"


def test_a_model_meeting_another_rate_and_robot_warns_once_per_file(files: Files) -> None:
    result = runner.invoke(app, ["evaluate", "--model", str(files.mob), str(files.slow)], prog_name="fleet")
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert result.exit_code == 0, result.output
    assert warnings == [f"warning: {files.mob} was trained on 1000 Hz data, {files.slow} is 100 Hz m0609 (CLI-1); "
                        f"its DD/DF/FPn may not hold there"]


def test_a_model_on_data_like_its_training_data_gives_no_warning(files: Files) -> None:
    result = runner.invoke(app, ["evaluate", "--model", str(files.mob), str(files.free)], prog_name="fleet")
    assert result.exit_code == 0, result.output
    assert "warning:" not in result.stderr


def test_what_a_failed_job_wrote_stays_as_evidence(tmp_path: Path) -> None:
    from fleet.errors import discard_if_failed

    out = tmp_path / "job"
    with pytest.raises(RuntimeError), discard_if_failed(out):
        (out / "tries").mkdir(parents=True)
        (out / "verdict.json").write_text("{}")
        raise RuntimeError("export failed after the verdict")
    assert (out / "verdict.json").read_text() == "{}"
    with pytest.raises(RuntimeError), discard_if_failed(tmp_path / "empty"):
        (tmp_path / "empty" / "tries").mkdir(parents=True)
        raise RuntimeError("failed before writing anything")
    assert not (tmp_path / "empty").exists()
