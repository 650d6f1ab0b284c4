"""The unit agent: runs the station program on the unit, uploads it, installs model offers, runs the detector.

    fleet agent run --serial SN --state DIR [--replay FILE] [--minutes 60] [--endpoint E]

The unit is the digital twin by default (`pipelines.sim`: the unit drawn from its serial and the fleet
seed, optionally with a defective joint), or `--replay FILE`: any recording or imported log stands in
for a real robot. The agent declares a liveliness token `alive/units/{serial}`, uploads with resume and
backoff (`fleet.agent.uploader`), installs each offer through `fleet.agent.installer` (signature,
sha256, atomic, previous kept) and acknowledges it, and runs `fleet.agent.runtime` with the installed model.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from fleet.agent.offers import OfferListener
from fleet.agent.uploader import UploadResult, upload_file
from fleet.transport import keys
from fleet.transport.messages import ModelAck


@dataclass(frozen=True)
class TwinUnit:
    """A twin unit: serial, fleet seed, robot preset, tool, and defects (joint, Coulomb and viscous factors)."""

    serial: str
    fleet_seed: int = 7
    robot: str = "ur5"
    tool_kg: float = 0.0
    defects: tuple[tuple[int, float, float], ...] = field(default_factory=tuple)

    def twin(self) -> Any:
        """Return the TwinConfig of this unit's robot model, with its defects drawn in."""
        from pipelines.sim.config import twin_config

        config = twin_config(self.robot)
        for joint, coulomb, viscous in self.defects:
            config = config.with_defect(self.serial, joint, coulomb_factor=coulomb, viscous_factor=viscous)
        return config

    def nominal_robot(self) -> Any:
        """Return the unit's nominal model (URDF + declared tool) that its runtime observer uses."""
        from pipelines.dynamics.robot import Tool
        from pipelines.sim.runner import nominal_model

        config = self.twin()
        return nominal_model(config, Tool(self.tool_kg, config.robot.tool_com_m))

    def record(self, scenario: str, minutes: float, out: Path, *, session: str = "eol") -> Path:
        """Run one program (`free_motion`, `station_probe`, ...) on the twin unit and write its recording."""
        from pipelines.sim.runner import Session, simulate_to_file

        spec = Session(self.serial, self.fleet_seed, scenario, self.tool_kg, minutes * 60.0, session=session)
        return simulate_to_file(self.twin(), spec, out)


def replay_robot(path: Path) -> Any:
    """Return the nominal robot model a replayed recording was made with (its header's robot preset and tool)."""
    from pipelines.data.recording import read_header
    from pipelines.dynamics.robot import Tool
    from pipelines.sim.config import twin_config
    from pipelines.sim.runner import nominal_model

    header = read_header(path)
    config = twin_config(header.robot_model)
    x, y, z = header.tool_com_m
    return nominal_model(config, Tool(header.tool_mass_kg, (x, y, z)))


class UnitAgent:
    """The agent of one unit on a zenoh session: liveliness, upload, model offers → installer → ack."""

    def __init__(self, session: zenoh.Session, serial: str, state_dir: Path, trusted_keys: Any) -> None:
        from fleet.agent.installer import ModelInstaller

        self.session, self.serial = session, serial
        self.installer = ModelInstaller(state_dir, trusted_keys, serial=serial)
        self._acked = threading.Condition()
        self.listener = OfferListener(session, serial, self._install, on_ack=self._on_ack)
        self._token = session.liveliness().declare_token(keys.alive_unit(serial))

    def close(self) -> None:
        """Stop listening for offers and drop the liveliness token."""
        self.listener.close()
        self._token.undeclare()

    def upload(self, path: Path, *, session_id: str, robot_model: str, timeout_s: float = 600.0,
               **options: Any) -> UploadResult:
        """Upload one recording (resume + backoff) and return how the intake judged it."""
        return upload_file(self.session, path, serial=self.serial, session_id=session_id, robot_model=robot_model,
                           timeout_s=timeout_s, **options)

    def wait_for_install(self, version: int, timeout_s: float) -> ModelAck:
        """Wait for the ack of an offer of `version` (asking the service for its offer now and then)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ack = next((a for a in reversed(self.listener.acks) if a.version == version), None)
            if ack is not None:
                return ack
            with self._acked:
                self._acked.wait(timeout=1.0)
            if not any(a.version == version for a in self.listener.acks):
                self.listener.fetch(timeout_s=1.0)
        raise TimeoutError(f"unit {self.serial}: no offer of version {version} within {timeout_s:.0f} s")

    def detector(self, robot: Any, *, cf: bool = True) -> Any:
        """Return the runtime detector of the installed model for `robot` (the unit's nominal model)."""
        from fleet.agent.runtime import RuntimeDetector

        current = self.installer.current()
        if current is None:
            raise RuntimeError(f"unit {self.serial} has no installed model")
        return RuntimeDetector.from_installed(current.model_dir, robot, cf=cf)

    def _install(self, artifact: bytes, manifest_json: str) -> int:
        return self.installer.install(artifact, manifest_json).version

    def _on_ack(self, ack: ModelAck) -> None:
        with self._acked:
            self._acked.notify_all()
