"""Fixtures for the registry tests: real (tiny) ONNX models and a registry with a signing key."""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

# This folder is named like the package. Run as `.venv/bin/pytest`, the repository root is not on
# sys.path but tests/ is, so `import registry` would find this folder as a namespace package and
# skip registry/__init__.py. Put the repository first and drop such a namespace import.
# (A project-wide fix is `pythonpath = ["."]` under [tool.pytest.ini_options].)
_REPO = str(Path(__file__).resolve().parents[2])
if _REPO not in sys.path:
    sys.path.insert(0, _REPO)
if getattr(sys.modules.get("registry"), "__file__", "") is None:
    for _name in [n for n in sys.modules if n == "registry" or n.startswith("registry.")]:
        del sys.modules[_name]

import onnx  # noqa: E402
import onnx.helper as oh  # noqa: E402
import pytest  # noqa: E402
from blob_backends import BACKENDS, prepare_home  # noqa: E402

from registry.api import Registry  # noqa: E402
from registry.manifest import ManifestExtra, load_manifest_extra  # noqa: E402

#: ONNX metadata every test model carries (what the release policy requires of a unit model)
LAYOUT = "[batch, 6 joints, 5 steps x F features]"


def make_onnx(seed: int, *, version: str | None = None, threshold: str = "0.99",
              props: dict[str, str] | None = None) -> bytes:
    """Return a valid single-file ONNX model y = x + w whose bytes differ per seed."""
    weight = oh.make_tensor("w", onnx.TensorProto.FLOAT, [6], [float(seed + i) for i in range(6)])
    graph = oh.make_graph(
        [oh.make_node("Add", ["x", "w"], ["y"])], f"detector_{seed}",
        [oh.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [6])],
        [oh.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [6])], initializer=[weight])
    model = oh.make_model(graph, opset_imports=[oh.make_opsetid("", 17)])
    oh.set_model_props(model, {"model_version": version or str(seed), "threshold": threshold,
                               "feature_version": "ver4", "input_layout": LAYOUT, "cf_ms": "3.0",
                               "training_data_sha256": "[]", "detector": "mnn", **(props or {})})
    onnx.checker.check_model(model)
    return model.SerializeToString()


def dataset_hash(label: str) -> str:
    """A stand-in content hash for a named data set."""
    return hashlib.sha256(label.encode()).hexdigest()


def extra_for(r_col: float, dd_mean_ms: float, *, parent: tuple[str, int] | None = None,
              passed: bool = True) -> ManifestExtra:
    """A training-side manifest as the fine-tune job would write it."""
    return load_manifest_extra({
        "parent": None if parent is None else {"name": parent[0], "version": parent[1]},
        "datasets": [{"name": "target-free-motion", "sha256": dataset_hash("free"), "role": "train",
                      "rows": 360_000},
                     {"name": "source-collisions", "sha256": dataset_hash("coll"), "role": "train"}],
        "hyperparameters": {"r_col": r_col, "learning_rate": 2e-6, "epochs": 50, "seed": 7,
                            "extra": {"batch_size": 1000}},
        "metrics": {"dd_mean_ms": dd_mean_ms, "df": 0, "fpn_per_h": 4.0},
        "gate": {"accepted": passed, "reasons": [] if passed else ["fpn_upper_bound 12.1 > 10"]},
        "software": {"torch": "2.13.0"},
    })


def manifest_dict(**changes: object) -> dict[str, object]:
    """A complete, valid unit-model manifest as a dict, with `changes` applied."""
    base: dict[str, object] = {
        "schema_version": 1, "name": "unit/UR5-0042", "kind": "unit", "version": 3, "serial": "UR5-0042",
        "artifact": {"sha256": "ab" * 32, "size": 5855}, "created_at": "2025-03-01T12:00:00+01:00",
        "parent": {"name": "mnn-ur5", "version": 2},
        "datasets": [{"name": "target-free-motion", "sha256": "cd" * 32, "rows": 360000}],
        "hyperparameters": {"r_col": 0.025, "learning_rate": 2e-6, "epochs": 50, "seed": 7},
        "metrics": {"dd_mean_ms": 12.7, "df": 0}, "gate": {"accepted": True},
    }
    base.update(changes)
    return base


@pytest.fixture(scope="session")
def manifest_fields() -> Callable[..., dict[str, object]]:
    """Factory of valid manifest dicts: manifest_fields(metrics={...}) overrides fields."""
    return manifest_dict


@pytest.fixture(scope="session")
def training_extra() -> Callable[..., ManifestExtra]:
    """Factory of training-side manifests: training_extra(r_col, dd_mean_ms, parent=(name, v))."""
    return extra_for


@pytest.fixture(scope="session")
def onnx_bytes() -> Callable[..., bytes]:
    """Factory for distinct real ONNX models: onnx_bytes(seed)."""
    return make_onnx


@pytest.fixture(params=BACKENDS, ids=[f"{b}-blobs" for b in BACKENDS])
def blob_backend(request: pytest.FixtureRequest) -> str:
    """Which blob store the registry under test uses: `local` (the folder) or `s3` (a local moto server)."""
    return str(request.param)


@pytest.fixture
def registry_home(tmp_path: Path, blob_backend: str, request: pytest.FixtureRequest) -> Path:
    """A fleet home (`tmp_path/home`) whose registry keeps its blobs on the backend under test."""
    server = request.getfixturevalue("s3_server") if blob_backend == "s3" else None
    return prepare_home(tmp_path / "home", blob_backend, server)


@pytest.fixture
def registry(registry_home: Path) -> Iterator[Registry]:
    """An empty registry with a signing key, in a temporary directory, on each blob backend."""
    reg = Registry(registry_home / "registry")
    reg.keygen(actor="test")
    yield reg
    reg.close()
