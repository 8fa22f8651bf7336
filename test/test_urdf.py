"""urdf/shoulder.urdf against the kinematics module, the topic contract and robot.yaml.

The URDF is parsed with xml.etree (no ROS needed) and its joint chain composed here from the
URDF rules (joint origin xyz / rpy = Rz(y) Ry(p) Rx(r), then a rotation about the joint axis by
the joint position), independently of ``shoulder_ros.model.kinematics``, whose Eqs. 1-10 it must
reproduce.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from shoulder_ros.model import kinematics
from shoulder_ros.model.parameters import config_dir, load_robot_parameters
from shoulder_ros.model.yamlio import safe_load_file

URDF = Path(__file__).resolve().parents[1] / "urdf" / "shoulder.urdf"


def _floats(text: str | None, default: str = "0 0 0") -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


def _rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (rad) about the unit vector ``axis``."""
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r)."""
    ex, ey, ez = np.eye(3)
    return _rot_axis(ez, y) @ _rot_axis(ey, p) @ _rot_axis(ex, r)


def _homogeneous(rot: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, xyz
    return t


class Urdf:
    """The joints of a URDF file by child link, enough to walk a chain."""

    def __init__(self, path: Path) -> None:
        self.root = ET.parse(path).getroot()
        self.links = [e.get("name") for e in self.root.findall("link")]
        self.joints = {j.get("name"): j for j in self.root.findall("joint")}
        self.by_child = {j.find("child").get("link"): j for j in self.joints.values()}

    def chain(self, tip: str) -> list[ET.Element]:
        """Joints from the root link to ``tip``, root first."""
        out = []
        link = tip
        while link in self.by_child:
            j = self.by_child[link]
            out.append(j)
            link = j.find("parent").get("link")
        return out[::-1]

    def transform(self, tip: str, positions: dict[str, float]) -> np.ndarray:
        """4x4 pose of ``tip`` in the root frame for the given joint positions (rad)."""
        t = np.eye(4)
        for j in self.chain(tip):
            origin = j.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None)
            rpy = _floats(origin.get("rpy") if origin is not None else None)
            t = t @ _homogeneous(_rpy(*rpy), xyz)
            kind = j.get("type")
            if kind in ("revolute", "continuous"):
                axis = _floats(j.find("axis").get("xyz"), "1 0 0")
                t = t @ _homogeneous(_rot_axis(axis, positions[j.get("name")]), np.zeros(3))
            elif kind != "fixed":
                raise AssertionError(f"joint type {kind!r} not expected in this URDF")
        return t


@pytest.fixture(scope="module")
def urdf() -> Urdf:
    return Urdf(URDF)


@pytest.fixture(scope="module")
def robot():
    return load_robot_parameters()


def test_one_tree_rooted_at_base(urdf):
    roots = [lk for lk in urdf.links if lk not in urdf.by_child]
    assert roots == ["base"]  # the kinematics node's default base_frame
    assert len(urdf.by_child) == len(urdf.joints) == len(urdf.links) - 1  # a tree: one parent per link
    assert [j.get("name") for j in urdf.chain("tip")] == ["shoulder_pitch", "shoulder_yaw", "tip_joint"]


def test_joint_names_are_the_contract(urdf):
    joints = safe_load_file(f"{config_dir()}/contract.yaml")["joints"]
    movable = {n for n, j in urdf.joints.items() if j.get("type") != "fixed"}
    assert movable == set(joints["joint_states_order"]) == set(joints["link"]) | set(joints["motors"])
    for name in joints["link"]:
        assert urdf.joints[name].get("type") == "revolute"
    for name in joints["motors"]:
        assert urdf.joints[name].get("type") == "continuous"
        # the motor joints carry no link: nothing hangs below their rotor frames
        child = urdf.joints[name].find("child").get("link")
        assert not [j for j in urdf.joints.values() if j.find("parent").get("link") == child]


def test_tip_matches_eqs_1_10(urdf, robot):
    """Tip position (and the link orientation) from the URDF chain = kinematics.tip_position /
    rotation_matrix at 50 random postures within the limits, and at the corners."""
    lim = robot.geometry.joint_limit_rad
    lo = robot.geometry.link_length_m
    rng = np.random.default_rng(10)
    postures = list(rng.uniform(-lim, lim, size=(50, 2))) + [(s * lim, u * lim) for s in (-1, 1) for u in (-1, 1)]
    for pitch, yaw in postures:
        # the motor joints take arbitrary values: they must not move the tip
        q = {"shoulder_pitch": pitch, "shoulder_yaw": yaw, "motor_right": 3.0, "motor_left": -7.0}
        t = urdf.transform("tip", q)
        np.testing.assert_allclose(t[:3, 3], kinematics.tip_position(pitch, yaw, lo), rtol=0, atol=1e-9)
        np.testing.assert_allclose(t[:3, :3], kinematics.rotation_matrix(pitch, yaw), rtol=0, atol=1e-12)
    # at zero the link hangs along -Z (Y up)
    np.testing.assert_allclose(urdf.transform("tip", dict.fromkeys(urdf.joints, 0.0))[:3, 3], [0, 0, -lo], atol=1e-15)


def test_limits_from_robot_yaml(urdf, robot):
    m = robot.motor
    motor_torque = m.torque_constant_nm_per_a * m.current_limit_a  # N m, the drive's current limit
    motor_speed = m.bus_voltage_v / m.back_emf_v_s_per_rad  # rad/s, no-load speed at the bus voltage
    # joint rates from motor rates (Eqs. 1-6, a linear map A); joint torques by virtual work A^-T
    a = np.column_stack([np.array(kinematics.motor_to_joint(*e)) for e in np.eye(2)])
    joint_rate = np.abs(a @ [motor_speed, motor_speed]).max()
    joint_torque = np.abs(np.linalg.solve(a.T, [motor_torque, motor_torque])).max()
    for name in ("shoulder_pitch", "shoulder_yaw"):
        lim = urdf.joints[name].find("limit")
        assert float(lim.get("lower")) == -robot.geometry.joint_limit_rad
        assert float(lim.get("upper")) == robot.geometry.joint_limit_rad
        assert math.degrees(float(lim.get("upper"))) == pytest.approx(65.0, abs=1e-12)
        assert float(lim.get("effort")) == pytest.approx(joint_torque, rel=1e-3)
        assert float(lim.get("velocity")) == pytest.approx(joint_rate, rel=1e-3)
    for name in ("motor_right", "motor_left"):
        lim = urdf.joints[name].find("limit")
        assert float(lim.get("effort")) == pytest.approx(motor_torque, rel=1e-3)
        assert float(lim.get("velocity")) == pytest.approx(motor_speed, rel=1e-3)


def test_link_inertial_from_robot_yaml(urdf, robot):
    """Mass and centre of mass as in robot.yaml; the inertia about the centre of mass, moved back to
    the shoulder centre by the parallel-axis theorem, is DESIGN's diag(I_xx, I_yy, I_zz)."""
    inertia = robot.inertia
    link = next(e for e in urdf.root.findall("link") if e.get("name") == "link")
    inertial = link.find("inertial")
    mass = float(inertial.find("mass").get("value"))
    com = _floats(inertial.find("origin").get("xyz"))
    assert mass == inertia.link_mass_kg
    np.testing.assert_allclose(com, [0.0, 0.0, -inertia.link_com_m], atol=1e-15)
    i = inertial.find("inertia")
    i_com = np.array([[float(i.get(k)) for k in row]
                      for row in (("ixx", "ixy", "ixz"), ("ixy", "iyy", "iyz"), ("ixz", "iyz", "izz"))])
    i_origin = i_com + mass * (com @ com * np.eye(3) - np.outer(com, com))
    np.testing.assert_allclose(i_origin, np.diag([inertia.link_ixx_kg_m2, inertia.link_iyy_kg_m2,
                                                  inertia.link_izz_kg_m2]), rtol=0, atol=1e-12)
