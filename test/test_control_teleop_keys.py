"""Key mapping and held-key state of the keyboard teleop (no terminal, no ROS)."""
import pytest

from shoulder_ros.control.teleop_keys import TeleopState, map_key


def test_mapping():
    assert map_key("w").kind == "twist" and map_key("w").direction.tolist() == [0, 1, 0]
    assert map_key("D").direction.tolist() == [1, 0, 0]
    assert map_key("e").direction.tolist() == [0, 0, -1]
    assert map_key("i").kind == "jog" and map_key("l").direction.tolist() == [0, -1]
    assert map_key(" ").kind == "stop" and map_key("x").kind == "quit" and map_key("\x03").kind == "quit"
    assert map_key("z").kind == "none"


def test_held_key_state():
    st = TeleopState(speed_m_s=0.1, jog_step_rad=0.02, hold_s=0.25)
    assert st.twist(0.0).tolist() == [0, 0, 0]
    st.on_key("a", 1.0)
    assert st.twist(1.1) == pytest.approx([-0.1, 0, 0])
    assert st.twist(1.3).tolist() == [0, 0, 0]  # released
    st.on_key("+", 1.3)
    st.on_key("w", 1.4)
    assert st.twist(1.45) == pytest.approx([0, 0.125, 0])
    st.on_key(" ", 1.5)
    assert st.twist(1.5).tolist() == [0, 0, 0]
    assert st.on_key("j", 2.0) == pytest.approx([0, 0.02])
    st.on_key("x", 3.0)
    assert st.quit


def test_jog_target_clamped_to_the_limits():
    import math

    import numpy as np

    from shoulder_ros.control.teleop_keys import jog_target

    bound = math.radians(62.0)
    q = np.array([math.radians(61.5), -0.1])
    for _ in range(5):  # five jogs of 1 deg towards the stop end at the bound
        q = jog_target(q, np.radians([1.0, 0.0]), bound)
    assert q[0] == pytest.approx(bound) and q[1] == -0.1
    q = jog_target(q, np.radians([-1.0, 0.0]), bound)  # the way back starts at the bound
    assert q[0] == pytest.approx(bound - math.radians(1.0))
    assert jog_target([0.0, -2.0], [0.0, 0.0], bound)[1] == pytest.approx(-bound)
