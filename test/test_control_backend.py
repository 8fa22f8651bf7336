"""The backend interface (no ROS): lifecycle transitions, zero/disabled writes outside ``active``,
lookup by name through entry points - including a backend of another distribution found without
any edit of this package."""
import sys
import textwrap

import numpy as np
import pytest

from shoulder_ros.control.backend import (ENTRY_POINT_GROUP, BackendError, MotorBackend, backend_names,
                                          make_backend)


class Recorder(MotorBackend):
    """Keeps every device write."""

    name = "recorder"

    def __init__(self):
        super().__init__()
        self.writes = []

    def on_write(self, current_setpoint_a, enabled):
        self.writes.append((list(current_setpoint_a), enabled))

    def read(self):
        return None


def test_lifecycle_and_writes():
    b = Recorder()
    assert b.state == "unconfigured"
    b.write(np.array([1.0, 2.0]), True)  # unconfigured: nothing reaches the device
    assert b.writes == []
    with pytest.raises(BackendError):
        b.activate()
    b.configure()
    b.write(np.array([1.0, 2.0]), True)  # inactive: zero current, amplifiers disabled
    assert b.writes[-1] == ([0.0, 0.0], False)
    b.activate()
    b.write(np.array([1.0, 2.0]), True)
    assert b.state == "active" and b.writes[-1] == ([1.0, 2.0], True)
    b.deactivate()
    assert b.state == "inactive" and b.writes[-1] == ([0.0, 0.0], False)
    b.activate()
    b.error("encoder fault")
    assert b.state == "error" and b.writes[-1] == ([0.0, 0.0], False)
    assert b.status() == {"backend_state": "error", "backend_error": "encoder fault"}
    b.write(np.array([1.0, 2.0]), True)
    assert b.writes[-1] == ([0.0, 0.0], False)  # the error write; nothing new
    with pytest.raises(BackendError):
        b.activate()
    b.configure()  # recovery
    assert b.state == "inactive" and b.error_reason == ""
    b.close()
    assert b.state == "finalized"
    with pytest.raises(BackendError):
        b.configure()


def test_builtin_backends_by_name():
    assert {"sim", "emulator"} <= set(backend_names())
    emu = make_backend("emulator", {"emulator_model": "nominal", "rate_hz": 500.0, "emulator_stepping": "lockstep"})
    assert emu.name == "emulator" and emu.state == "inactive" and emu.dt_s == pytest.approx(2e-3)
    with pytest.raises(ValueError, match="sim backend .* needs the driver's rclpy node"):
        make_backend("sim", {})
    with pytest.raises(ValueError, match="unknown backend 'ethercat'.*canopen.*emulator.*sim"):
        make_backend("ethercat", {})


def test_a_third_party_backend_is_found_through_its_entry_point(tmp_path, monkeypatch):
    """A distribution outside this package declares a backend in the entry-point group; the
    driver's lookup finds and builds it."""
    pkg = tmp_path / "acme_drive"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent('''
        from shoulder_ros.control.backend import MotorBackend

        class AcmeBackend(MotorBackend):
            name = "acme"

            def __init__(self, options):
                super().__init__()
                self.options = dict(options)
                self.sent = []

            def on_write(self, current_setpoint_a, enabled):
                self.sent.append((float(current_setpoint_a[0]), float(current_setpoint_a[1]), enabled))

            def read(self):
                return None

        def make(options, node=None):
            return AcmeBackend(options)
    '''))
    dist = tmp_path / "acme_drive-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-drive\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nacme = acme_drive:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "acme" in backend_names()
    b = make_backend("acme", {"port": "can0"})
    assert type(b).__name__ == "AcmeBackend" and b.options == {"port": "can0"} and b.state == "inactive"
    b.activate()
    b.write(np.array([0.5, -0.5]), True)
    assert b.sent[-1] == (0.5, -0.5, True)
    sys.modules.pop("acme_drive", None)
