"""Processes at once and processes that die: distinct versions, no torn writes, nothing half-visible."""

from __future__ import annotations

import hashlib
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from registry.api import Registry
from registry.errors import NotFoundError
from registry.maintenance import collect_garbage

REPO = Path(__file__).resolve().parents[2]

ONNX_MAKER = """
import onnx, onnx.helper as oh
def make_onnx(label):  # a real single-file ONNX model whose weights (and bytes) depend on `label`
    values = [float(b) for b in label.encode()] * 50
    w = oh.make_tensor("w", onnx.TensorProto.FLOAT, [len(values)], values)
    graph = oh.make_graph([oh.make_node("Add", ["x", "w"], ["y"])], "g",
                          [oh.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [len(values)])],
                          [oh.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [len(values)])], initializer=[w])
    model = oh.make_model(graph, opset_imports=[oh.make_opsetid("", 17)])
    oh.set_model_props(model, {"model_version": label, "threshold": "0.99", "feature_version": "ver4",
                               "input_layout": "[batch, 6, 5 x F]"})
    return model.SerializeToString()
"""

PUBLISHER = ONNX_MAKER + """
import sys, time
from pathlib import Path
import registry.db as db
from registry.api import Registry
root, go, tag, count = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
next_version = db.next_version
def slow_next_version(conn, name):  # widen the read-then-insert window so a missing lock shows
    version = next_version(conn, name)
    time.sleep(0.005)
    return version
db.next_version = slow_next_version
reg = Registry(root)
while not go.exists():
    time.sleep(0.002)
from registry.errors import DuplicateArtifactError
versions = [reg.publish(make_onnx(f"{tag}-{i}"), name="mnn-ur5", kind="baseline", actor=tag).version
            for i in range(count)]
try:  # both publish the same bytes: exactly one gets a version, the other is told it exists
    versions.append(reg.publish(make_onnx("shared"), name="mnn-ur5", kind="baseline", actor=tag).version)
except DuplicateArtifactError:
    pass
print(" ".join(map(str, versions)))
"""

CRASHER = ONNX_MAKER + """
import os, signal, sys
from pathlib import Path
import registry.db as db
from registry.api import Registry
from registry.store import ArrowFsBlobStore, LocalBlobStore
root, point = Path(sys.argv[1]), sys.argv[2]

def die():
    sys.stdout.flush()
    os.kill(os.getpid(), signal.SIGKILL)

if point == "mid_blob_write":  # the temp file (or object) is complete, the rename (or copy) never happens
    LocalBlobStore._publish_temp = ArrowFsBlobStore._publish_temp = lambda self, temp, digest: die()
elif point == "after_blob_write":  # blob in place, the metadata transaction has just begun
    db.next_version = lambda conn, name: die()
elif point == "before_commit":  # model row inserted inside the transaction, COMMIT never runs
    def log_then_die(conn, **fields):  # noqa: ARG001
        print("rows inside the transaction:", conn.execute("SELECT count(*) FROM models").fetchone()[0])
        die()
    db.log_event = log_then_die
reg = Registry(root)
reg.publish(make_onnx("a model that never lands"), name="mnn-ur5", kind="baseline")
print("survived")
"""


_MAKER: dict[str, Callable[[str], bytes]] = {}
exec(ONNX_MAKER, _MAKER)  # noqa: S102 - the same make_onnx here as in the child processes
make_onnx = _MAKER["make_onnx"]


def _spawn(code: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO)


def test_two_processes_publishing_at_once_get_distinct_versions(registry_home: Path, tmp_path: Path) -> None:
    root, go, count = registry_home / "registry", tmp_path / "go", 8
    with Registry(root) as reg:
        reg.keygen(actor="setup")
    workers = [_spawn(PUBLISHER, str(root), str(go), tag, str(count)) for tag in ("station-a", "station-b")]
    go.touch()
    outputs = [w.communicate(timeout=120) for w in workers]
    assert [w.returncode for w in workers] == [0, 0], [err for _, err in outputs]
    versions = [list(map(int, out.split())) for out, _ in outputs]
    assert sorted(versions[0] + versions[1]) == list(range(1, 2 * count + 2))
    assert all(v == sorted(v) for v in versions) and sorted(map(len, versions)) == [count, count + 1]
    with Registry(root) as reg:
        report = reg.verify()
        assert report.ok and report.checked == 2 * count + 1, report.problems
        for tag, mine in zip(("station-a", "station-b"), versions, strict=True):
            for i, version in enumerate(mine[:-1]):
                manifest = reg.resolve(f"mnn-ur5:{version}")
                expected = make_onnx(f"{tag}-{i}")
                assert manifest.artifact.sha256 == hashlib.sha256(expected).hexdigest()
                assert reg.read_artifact(manifest.ref) == expected
        assert len(list(reg.store.digests())) == 2 * count + 1
        assert [e.action for e in reg.audit_log()].count("publish") == 2 * count + 1


@pytest.mark.parametrize("point", ["mid_blob_write", "after_blob_write", "before_commit"])
def test_a_publisher_killed_mid_publish_leaves_nothing_half_visible(registry_home: Path, point: str) -> None:
    root = registry_home / "registry"
    with Registry(root) as reg:
        reg.keygen(actor="setup")
    crasher = _spawn(CRASHER, str(root), point)
    out, err = crasher.communicate(timeout=120)
    assert crasher.returncode == -signal.SIGKILL, err
    assert "survived" not in out
    if point == "before_commit":
        assert "rows inside the transaction: 1" in out
    with Registry(root) as reg:
        assert reg.list_models() == []
        with pytest.raises(NotFoundError):
            reg.resolve("mnn-ur5")
        report = reg.verify()
        assert report.ok and report.checked == 0
        assert [e.action for e in reg.audit_log()] == ["keygen"]
        orphans = list(reg.store.digests())
        assert len(orphans) == (0 if point == "mid_blob_write" else 1)
        gc = collect_garbage(reg, dry_run=False, actor="qe", temp_older_than_s=0)
        assert gc.removed == orphans
        assert gc.temp_removed == (1 if point == "mid_blob_write" else 0)
        assert list(reg.store.digests()) == [] and reg.store.remove_stale_temp(older_than_s=0) == 0
        assert reg.publish(make_onnx("the retry"), name="mnn-ur5", kind="baseline").version == 1
