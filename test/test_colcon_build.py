"""`colcon build` of the package in a scratch workspace installs every console script and the share
files (the ament_python layout `ros2 run shoulder_ros <node>` relies on)."""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).parent / "colcon"

pytest.importorskip("colcon_core")


def _console_scripts() -> list[str]:
    """Console script names declared in setup.py (parsed, not executed)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == "console_scripts":
                    return [ast.literal_eval(e).split("=")[0].strip() for e in v.elts]
    raise AssertionError("no console_scripts in setup.py")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    if not COLCON.exists():
        pytest.skip(f"colcon executable not found at {COLCON}")
    ws = tmp_path_factory.mktemp("ws")
    pkg = ws / "src" / "shoulder_ros"
    pkg.mkdir(parents=True)
    for f in ("package.xml", "setup.py", "setup.cfg"):
        shutil.copy2(ROOT / f, pkg / f)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for d in ("resource", "shoulder_ros", "msg_config", "urdf"):
        shutil.copytree(ROOT / d, pkg / d, ignore=ignore)
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(COLCON.parent), env.get("PATH", "")])
    env.setdefault("AMENT_PREFIX_PATH", str(Path(sys.executable).parents[1]))
    res = subprocess.run([str(COLCON), "build", "--base-paths", "src"], cwd=ws, env=env,
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    return ws / "install" / "shoulder_ros"


def test_console_scripts_installed(installed):
    scripts = _console_scripts()
    assert {"recorder", "shoulder-stack", "plant_sim", "motor_driver"} <= set(scripts)
    for name in scripts:
        exe = installed / "lib" / "shoulder_ros" / name
        assert exe.is_file(), f"missing {exe}"
        assert os.access(exe, os.X_OK), f"not executable: {exe}"


def test_share_files_installed(installed):
    share = installed / "share"
    assert (share / "shoulder_ros" / "package.xml").is_file()
    assert (share / "shoulder_ros" / "msg_config" / "robot.yaml").is_file()
    assert (share / "shoulder_ros" / "msg_config" / "contract.yaml").is_file()
    assert (share / "shoulder_ros" / "urdf" / "shoulder.urdf").is_file()
    assert (share / "ament_index" / "resource_index" / "packages" / "shoulder_ros").is_file()


def test_python_packages_installed(installed):
    """Every source package (directory with modules) is installed: a missing __init__.py drops it."""
    site = list(installed.glob("lib/python3*/site-packages"))
    assert site, f"no site-packages under {installed}"
    src_pkgs = sorted({p.parent.relative_to(ROOT) for p in (ROOT / "shoulder_ros").rglob("*.py")
                       if "__pycache__" not in p.parts})
    missing = [str(d) for d in src_pkgs if not (site[0] / d / "__init__.py").is_file()]
    assert not missing, f"packages not installed (missing __init__.py in the source?): {missing}"
    assert (site[0] / "shoulder_ros" / "nodes" / "recorder.py").is_file()
