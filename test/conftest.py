"""Shared fixtures: an isolated ROS environment per test module and an rclpy Context per test.

Every test module that uses ``ros_env`` gets its own ``ROS_DOMAIN_ID`` (a module may pin one with a
module-level ``ROS_DOMAIN_ID = N``; otherwise the next id of ``DOMAIN_POOL``), localhost-only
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

#: Domain ids handed out to test modules that do not pin one (this project's test range).
DOMAIN_POOL = range(100, 131)
_domains = itertools.cycle(DOMAIN_POOL)


def shared_data_dir() -> Path:
    """``/work/shared/data`` located relative to the repository (``<root>/../shared/data``)."""
    return PROJECT_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="module")
def ros_env(request, tmp_path_factory):
    """Set ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOG_DIR for the module; yields the env."""
    domain = getattr(request.module, "ROS_DOMAIN_ID", None)
    if domain is None:
        domain = next(_domains)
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
