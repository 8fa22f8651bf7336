"""bag_io: JointState bags round trip in both storages, CSV, and the official rosbag2 test bags."""
from __future__ import annotations

import shutil
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from shoulder_ros.io.bag_io import (BagReadError, BagWriter, CsvFormatError, export_bag_csv,
                                          joint_state_table, read_bag, read_csv, recording_from_bag,
                                          write_csv)
from shoulder_ros.analysis.family import Recording

from conftest import shared_data_dir

OFFICIAL = shared_data_dir() / "rosbag2_official"
JOINTS = ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]
MOTORS = ["motor_right", "motor_left"]
T0 = 1_700_000_000_000_000_000


def _write_bag(path: Path, storage: str, n: int = 500, js_period_ns: int = 1_000_000,
               cmd_period_ns: int = 2_000_000, stamped: bool = True):
    """Joint states at 1/js_period, applied torques at 1/cmd_period; values known in closed form."""
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(n, 4))
    with BagWriter(path, storage) as w:
        for i in range(n):
            t = T0 + i * js_period_ns
            w.write_joint_state("joint_states", t + 50_000, JOINTS, pos[i], pos[i] * 2.0, pos[i] * 3.0,
                                stamp_ns=t if stamped else 0)
        for k in range(n * js_period_ns // cmd_period_ns):
            t = T0 + k * cmd_period_ns
            w.write_joint_state("/motor_driver/applied", t + 20_000, MOTORS, None, None, [0.01 * k, -0.02 * k],
                                stamp_ns=t if stamped else 0)
    return pos


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_joint_state_round_trip(tmp_path, storage):
    n = 400
    pos = _write_bag(tmp_path / "bag", storage, n=n)
    bag = read_bag(tmp_path / "bag")
    assert bag.storage == storage
    assert bag.counts() == {"joint_states": n, "motor_driver/applied": n // 2}
    assert bag.metadata_counts == {"/joint_states": n, "/motor_driver/applied": n // 2}
    js = joint_state_table(bag, "/joint_states")
    assert js["names"] == JOINTS
    np.testing.assert_array_equal(js["position"], pos)
    np.testing.assert_array_equal(js["velocity"], pos * 2.0)
    np.testing.assert_array_equal(js["effort"], pos * 3.0)
    np.testing.assert_array_equal(js["stamp_ns"], T0 + np.arange(n) * 1_000_000)
    np.testing.assert_array_equal(js["receive_ns"], T0 + np.arange(n) * 1_000_000 + 50_000)
    ap = joint_state_table(bag, "motor_driver/applied")
    assert np.isnan(ap["position"]).all()  # omitted arrays are written NaN-filled, not empty
    np.testing.assert_allclose(ap["effort"][:, 0], 0.01 * np.arange(n // 2))
    assert bag["joint_states"].rate_hz() == pytest.approx(1000.0, rel=1e-9)
    assert bag["motor_driver/applied"].rate_hz() == pytest.approx(500.0, rel=1e-9)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_recording_from_bag_resamples(tmp_path, storage):
    n = 400
    pos = _write_bag(tmp_path / "bag", storage, n=n)
    rec = recording_from_bag(tmp_path / "bag")
    assert rec.dt == pytest.approx(1e-3, rel=1e-9)
    assert len(rec) == n  # grid starts at the common first stamp T0
    # measurement: on the grid points exactly the recorded samples (stamps are the time base)
    np.testing.assert_allclose(rec.channels["joint_states/motor_left/position"], pos[:, 3], atol=1e-12)
    # input: zero-order hold of the 500 Hz torques -> each value twice
    eff = rec.channels["motor_driver/applied/motor_right/effort"]
    np.testing.assert_allclose(eff, 0.01 * (np.arange(n) // 2), atol=1e-12)
    assert "motor_driver/applied/motor_right/position" not in rec.channels  # all NaN: dropped
    assert rec.meta["counts"] == {"joint_states": n, "motor_driver/applied": n // 2}
    assert rec.meta["rates_hz"]["joint_states"] == pytest.approx(1000.0)
    assert rec.meta["rates_hz"]["motor_driver/applied"] == pytest.approx(500.0)
    assert rec.meta["t0_ns"] == T0
    assert rec.meta["time_base"]["joint_states"] == {"header_stamp": n, "receive_time": 0}
    assert Path(rec.meta["bag_path"]) == (tmp_path / "bag").resolve()


def test_receive_time_base_and_linear_interpolation(tmp_path):
    """Zero stamps -> receive times; a 300 Hz grid interpolates linearly between samples."""
    n = 300
    with BagWriter(tmp_path / "bag", "mcap") as w:
        for i in range(n):
            t = T0 + i * 1_000_000
            w.write_joint_state("joint_states", t, MOTORS, [0.5 * i, -i], None, None, stamp_ns=0)
            w.write_joint_state("motor_driver/applied", t, MOTORS, None, None, [1.0, 2.0], stamp_ns=0)
    rec = recording_from_bag(tmp_path / "bag", rate_hz=300.0)
    assert rec.meta["time_base"]["joint_states"] == {"header_stamp": 0, "receive_time": n}
    t_ms = rec.t * 1e3
    np.testing.assert_allclose(rec.channels["joint_states/motor_right/position"], 0.5 * t_ms, atol=1e-9)
    np.testing.assert_allclose(rec.channels["joint_states/motor_left/position"], -t_ms, atol=1e-9)
    assert rec.dt == pytest.approx(1 / 300.0)


def test_remap(tmp_path):
    with BagWriter(tmp_path / "bag") as w:
        for i in range(20):
            w.write_joint_state("/robot/js", T0 + i * 10_000_000, MOTORS, [i, i], [0, 0], [0, 0])
            w.write_joint_state("/robot/applied", T0 + i * 10_000_000, MOTORS, [0, 0], [0, 0], [i, -i])
    rec = recording_from_bag(tmp_path / "bag", remap={"/robot/js": "joint_states", "robot/applied": "/motor_driver/applied"})
    assert rec.meta["counts"] == {"joint_states": 20, "motor_driver/applied": 20}
    np.testing.assert_allclose(rec.channels["motor_driver/applied/motor_left/effort"], -np.arange(20))
    with pytest.raises(BagReadError, match="not in bag"):
        read_bag(tmp_path / "bag", topics=["joint_states"])


def test_short_bag_fails_loudly(tmp_path):
    """Rows deleted behind the metadata's back: read_bag must refuse with the counts."""
    _write_bag(tmp_path / "bag", "sqlite3", n=50)
    db = next((tmp_path / "bag").glob("*.db3"))
    con = sqlite3.connect(db)
    con.execute("DELETE FROM messages WHERE id % 5 = 0")
    con.commit()
    con.close()
    with pytest.raises(BagReadError) as err:
        read_bag(tmp_path / "bag")
    assert "expected 50 read 40" in str(err.value)


def test_missing_metadata_fails(tmp_path):
    _write_bag(tmp_path / "bag", "mcap", n=10)
    (tmp_path / "bag" / "metadata.yaml").unlink()
    with pytest.raises(BagReadError, match="metadata.yaml"):
        read_bag(tmp_path / "bag")


def test_writer_closes_on_exception(tmp_path):
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / "bag", "mcap") as w:
            for i in range(7):
                w.write_joint_state("joint_states", T0 + i, MOTORS, [i, i])
            raise RuntimeError("boom")
    assert read_bag(tmp_path / "bag").counts() == {"joint_states": 7}


# ------------------------------------------------------------------------------------------ CSV
def _rec() -> Recording:
    t = np.arange(5) * 0.001
    return Recording(t, {"joint_states/motor_right/position": np.sin(t) * np.pi,
                         "motor_driver/applied/motor_left/effort": np.array([0.1, np.nan, 1e-300, -2.5, 3.0])})


def test_csv_round_trip(tmp_path):
    rec = _rec()
    write_csv(rec, tmp_path / "r.csv")
    back = read_csv(tmp_path / "r.csv")
    np.testing.assert_array_equal(back.t, rec.t)
    assert list(back.channels) == list(rec.channels)
    for k in rec.channels:
        np.testing.assert_array_equal(back.channels[k], rec.channels[k])  # bit exact, NaN kept


@pytest.mark.parametrize("text, match", [
    ("a,b\n1,2\n", "no 't' column"),
    ("t,a\n0,1\n0.002,2\n0.001,3\n", r":4: column 't': time not strictly increasing"),
    ("t,a\n0,1\n0.001,x1\n", r":3: column 'a': non-numeric cell 'x1'"),
    ("t,a\n0,1\n0.001\n", r":3: 1 cells, header has 2"),
    ("t,a,a\n0,1,2\n", "duplicate"),
])
def test_csv_errors(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(CsvFormatError, match=match):
        read_csv(p)


def test_export_bag_csv(tmp_path):
    _write_bag(tmp_path / "bag", "sqlite3", n=100)
    rec = export_bag_csv(tmp_path / "bag", tmp_path / "out.csv")
    back = read_csv(tmp_path / "out.csv")
    assert len(back) == len(rec) == 100
    np.testing.assert_array_equal(back.channels["joint_states/shoulder_yaw/velocity"],
                                  rec.channels["joint_states/shoulder_yaw/velocity"])


# ------------------------------------------------------------------------------------------ official bags
@pytest.mark.skipif(not OFFICIAL.exists(), reason="shared rosbag2_official data not present")
@pytest.mark.parametrize("name", ["talker_sqlite3", "talker_mcap", "cdr_test_sqlite3", "cdr_test_mcap"])
def test_official_bags_read_completely(name):
    import yaml

    info = yaml.safe_load((OFFICIAL / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    declared = {e["topic_metadata"]["name"].lstrip("/"): e["message_count"] for e in info["topics_with_message_count"]}
    bag = read_bag(OFFICIAL / name)
    assert bag.counts() == declared
    assert sum(bag.counts().values()) == info["message_count"] > 0
    for td in bag.topics.values():
        assert len(td.messages) == td.count == td.expected
        assert np.all(np.diff(td.t_ns) >= 0)
    if name.startswith("talker"):
        # rosbags' directory reader yields 0 here (QoS mismatch metadata.yaml vs storage); we recover.
        assert bag.reader_path == "storage-files" and bag.notes
        assert [m.data for m in bag["topic"].messages] == [f"Hello, world! {i}" for i in range(10)]
        assert all(m.name == "minimal_publisher" for m in bag["rosout"].messages)
    else:
        assert bag.reader_path == "rosbags.Reader"


@pytest.mark.skipif(not OFFICIAL.exists(), reason="shared rosbag2_official data not present")
def test_official_bag_truncated_copy_is_refused(tmp_path):
    """A copy of talker_sqlite3 with messages removed: every reading path is short -> loud error."""
    dst = tmp_path / "talker"
    shutil.copytree(OFFICIAL / "talker_sqlite3", dst)
    for f in dst.iterdir():
        f.chmod(0o644)
    con = sqlite3.connect(dst / "talker.db3")
    con.execute("DELETE FROM messages WHERE id IN (SELECT id FROM messages ORDER BY id LIMIT 3)")
    con.commit()
    con.close()
    # storage counts now say 17; metadata.yaml still says 20: the reader must trust the larger one
    with pytest.raises(BagReadError, match=r"expected 10 read \d"):
        read_bag(dst)


def test_write_read_speed(tmp_path, capsys):
    """Throughput (measured, loosely bounded so a slow VM does not fail it). Process CPU time, not
    wall time: a stall of the machine is not the writer's cost (wall rates printed beside)."""
    n = 5000
    t, c = time.perf_counter(), time.process_time()
    with BagWriter(tmp_path / "bag", "mcap") as w:
        for i in range(n):
            w.write_joint_state("joint_states", T0 + i * 1_000_000, JOINTS, [i, 0, 0, 0], [0] * 4, [0] * 4)
    w_wall, w_rate = n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)
    t, c = time.perf_counter(), time.process_time()
    bag = read_bag(tmp_path / "bag")
    r_wall, r_rate = n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)
    assert bag.counts() == {"joint_states": n}
    with capsys.disabled():
        print(f"\n[bag_io] write {w_rate:.0f} msg/s of CPU ({w_wall:.0f} wall), "
              f"read+deserialise {r_rate:.0f} msg/s of CPU ({r_wall:.0f} wall)")
    assert w_rate > 2000 and r_rate > 2000
