"""ament_python package setup for shoulder_ros."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "shoulder_ros"


def _config_files():
    """Every file under msg_config/, installed under share/shoulder_ros/msg_config/."""
    entries = []
    for root, _dirs, files in os.walk("msg_config"):
        if files:
            entries.append((os.path.join("share", PACKAGE, root), [os.path.join(root, f) for f in files]))
    return entries


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/urdf", glob("urdf/*.urdf")),  # robot_state_publisher / RViz
        *_config_files(),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "rosbags", "numba", "matplotlib"],
    extras_require={"test": ["pytest"],
                    # the canopen motor_driver backend and its simulated CiA 402 drive (imported only there)
                    "canopen": ["python-can", "canopen"]},
    zip_safe=True,
    maintainer="shoulder_ros developers",
    maintainer_email="shoulder_ros@example.org",
    description="Two-DOF cable-driven compound shoulder joint: model, ROS 2 nodes and analysis",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_sim = shoulder_ros.nodes.plant_sim:main",
            "motor_driver = shoulder_ros.nodes.motor_driver:main",
            "kinematics = shoulder_ros.nodes.kinematics:main",
            "joint_controller = shoulder_ros.nodes.joint_controller:main",
            "teleop_keyboard = shoulder_ros.nodes.teleop_keyboard:main",
            "recorder = shoulder_ros.nodes.recorder:main",
            "shoulder-stack = shoulder_ros.nodes.stack:main",
            "shoulder-sim = shoulder_ros.sim_cli:main",
            "shoulder-analyze = shoulder_ros.analysis.cli:main",
            "shoulder-demo = shoulder_ros.demo:main",
        ],
        # motor_driver backends by name (shoulder_ros.control.backend.make_backend); a third-party
        # package adds one by declaring an entry point in this group in its own metadata
        "shoulder_ros.backends": [
            "sim = shoulder_ros.nodes.backends:make_sim_backend",
            "emulator = shoulder_ros.sim.emulator:make_emulator_backend",
            "canopen = shoulder_ros.control.canopen_backend:make_canopen_backend",
        ],
    },
)
