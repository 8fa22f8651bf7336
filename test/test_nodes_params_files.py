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



def test_every_node_has_a_params_file():
    from pathlib import Path

    from shoulder_ros.nodes.harness import NODE_REGISTRY

    shipped = {p.stem for p in Path(config_dir()).glob("*.yaml")}
    assert set(NODE_REGISTRY) <= shipped, sorted(set(NODE_REGISTRY) - shipped)


@pytest.mark.ros
def test_recorder_params_file_matches_declared_defaults(ros_context, tmp_path):
    """The recorder declares its parameters inline: construct it (output overridden, as the shipped
    "" would create ./bags/...) and compare every declared default with msg_config/recorder.yaml."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from shoulder_ros.nodes.recorder import Recorder

    params = safe_load_file(f"{config_dir()}/recorder.yaml")["/**"]["ros__parameters"]
    plain = Node("params_probe", context=ros_context)
    builtin = set(plain.get_parameters_by_prefix(""))  # rclpy's own (use_sim_time, ...)
    plain.destroy_node()
    node = Recorder(context=ros_context, parameter_overrides=[Parameter("output", value=str(tmp_path / "bag"))])
    try:
        declared = {k: p.value for k, p in node.get_parameters_by_prefix("").items() if k not in builtin}
    finally:
        node.destroy_node()
    assert set(params) == set(declared)
    assert params.pop("output") == "" and declared.pop("output") == str(tmp_path / "bag")
    for k, v in params.items():
        assert (list(declared[k]) if isinstance(v, list) else declared[k]) == v, k
