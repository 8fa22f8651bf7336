"""Each shipped msg_config/<node>.yaml uses the ``/**`` key and lists exactly the node's parameters
with its defaults (so the file documents what the node reads)."""
import importlib

import pytest

from shoulder_ros.model.parameters import config_dir
from shoulder_ros.model.yamlio import safe_load_file


@pytest.mark.parametrize("node", ["motor_driver", "plant_sim", "kinematics", "joint_controller", "teleop_keyboard"])
def test_params_file_matches_defaults(node):
    data = safe_load_file(f"{config_dir()}/{node}.yaml")
    assert list(data) == ["/**"]
    params = data["/**"]["ros__parameters"]
    defaults = importlib.import_module(f"shoulder_ros.nodes.{node}").DEFAULTS
    assert set(params) == set(defaults)
    for k, v in defaults.items():
        assert params[k] == v, k
