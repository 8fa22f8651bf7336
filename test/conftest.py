"""Shared fixtures: an isolated ROS environment per test module and an rclpy Context per test.

Every test module that uses ``ros_env`` gets its own ``ROS_DOMAIN_ID`` (a module may pin one with a
module-level ``ROS_DOMAIN_ID = N``; otherwise the next id of ``DOMAIN_POOL``; both shifted by this
run's slot, ``DOMAIN_SLOT_SHIFTS``, so that concurrent runs stay apart), localhost-only
discovery and ``ROS_LOG_DIR`` in a temporary directory. Child processes started by the test inherit
that environment (``ros_env`` returns it as a dict too).
"""
from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
if str(PROJECT_ROOT) not in sys.path:
    sys.path.insert(0, str(PROJECT_ROOT))

#: Domain ids handed out to test modules that do not pin one (this project's test range: 100-130,
#: pinned ones 140-159).
DOMAIN_POOL = range(100, 131)
_domains = itertools.cycle(DOMAIN_POOL)
#: Shifts of that range for concurrent test runs on one machine (two developers, a CI job next to a
#: local run): a run takes the first free slot, so two runs never share a domain, where each would
#: receive the other's joint_states. Fast DDS takes domain ids 0-232 (port 7400 + 250 id).
DOMAIN_SLOT_SHIFTS = (0, 73, -99)  # 100-159, 173-232, 1-60 (not 0, the default domain)


@pytest.fixture(scope="session")
def domain_shift():
    """This run's shift of the test domain ids: the first slot whose lock file (in the system's
    temporary directory) this process can lock; slot 0 with a warning when all are taken."""
    import fcntl
    import tempfile
    import warnings

    held = None
    shift = DOMAIN_SLOT_SHIFTS[0]
    for i, s in enumerate(DOMAIN_SLOT_SHIFTS):
        f = open(Path(tempfile.gettempdir()) / f"shoulder_ros_test_domains.{i}.lock", "a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        held, shift = f, s
        break
    if held is None:
        warnings.warn(f"{len(DOMAIN_SLOT_SHIFTS)} test runs already hold ROS domain slots; sharing slot 0")
    try:
        yield shift
    finally:
        if held is not None:
            held.close()  # releases the lock


def shared_data_dir() -> Path:
    """``/work/shared/data`` located relative to the repository (``<root>/../shared/data``)."""
    return PROJECT_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="module")
def ros_env(request, tmp_path_factory, domain_shift):
    """Set ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOG_DIR for the module; yields the env."""
    domain = getattr(request.module, "ROS_DOMAIN_ID", None)
    if domain is None:
        domain = next(_domains)
    domain += domain_shift
    log_dir = tmp_path_factory.mktemp("ros_log")
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS_DOMAIN_ID", str(domain))
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_LOG_DIR", str(log_dir))
    pythonpath = os.environ.get("PYTHONPATH", "")
    if str(PROJECT_ROOT) not in pythonpath.split(os.pathsep):
        mp.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(PROJECT_ROOT), pythonpath) if p))
    try:
        yield dict(os.environ)
    finally:
        mp.undo()


@pytest.fixture
def ros_domain_id(ros_env) -> int:
    """The module's ROS domain id."""
    return int(ros_env["ROS_DOMAIN_ID"])


@pytest.fixture
def ros_context(ros_env):
    """An rclpy Context initialised on the module's domain; shut down after the test."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
