"""rosbag2 input/output for the analysis (no rclpy): read complete bags, build recordings, CSV.

Reading never drops data silently. :func:`read_bag` compares the number of messages it obtained
per topic with the counts the bag itself declares (``metadata.yaml`` and the storage file) and, when
short, retries on a lower-level path before raising :class:`BagReadError` with expected and read
counts per topic.

Why the lower-level path exists: ``rosbags`` (0.11.x) ``Reader``/``AnyReader`` on a bag *directory*
only yields a storage file's messages for a connection whose topic, type **and** QoS profiles equal
those in ``metadata.yaml``. The official rosbag2 ``talker_*`` test bags store the "infinite"
durations (deadline, lifespan, lease duration) as ``2147483647 s / 4294967295 ns`` in the storage
file but as ``0 s / 0 ns`` in ``metadata.yaml``; every connection then fails to match and rosbags
yields 0 of their 20 messages without an error. Reading each storage file directly (its own topic
table or mcap channels) and matching topics by name and type reads all 20.

Time stamps: receive times from the bag in ns (int64). Recording time (s) is relative to ``t0_ns``
(stored in ``Recording.meta``); a message's time is its ``header.stamp`` when nonzero, otherwise its
bag receive time.
"""
from __future__ import annotations

import csv
import math
import sqlite3
from decimal import ROUND_HALF_EVEN, Decimal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from shoulder_ros.io.recording import Recording
from shoulder_ros.model.yamlio import safe_load_file

__all__ = [
    "BagReadError",
    "CsvFormatError",
    "TopicData",
    "BagData",
    "read_bag",
    "joint_state_table",
    "recording_from_bag",
    "write_csv",
    "read_csv",
    "BagWriter",
    "export_bag_csv",
    "JOINT_STATE",
    "DEFAULT_ZOH_TOPICS",
    "DEVICE_APPLIED_TOPIC",
    "DRIVER_APPLIED_TOPIC",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
FIELDS = ("position", "velocity", "effort")
#: The simulated device's own report of the set-point it stepped with (plant_sim, per step event).
DEVICE_APPLIED_TOPIC = "plant_sim/applied"
#: The driver's record of what it wrote (the contract's model input).
DRIVER_APPLIED_TOPIC = "motor_driver/applied"
#: Topics carrying model inputs (held constant between samples: zero-order hold).
DEFAULT_ZOH_TOPICS = (DEVICE_APPLIED_TOPIC, DRIVER_APPLIED_TOPIC, "motor_commands")


class BagReadError(RuntimeError):
    """A bag could not be read completely (message carries expected vs read counts per topic)."""


class CsvFormatError(ValueError):
    """A CSV file is not a valid recording (message names line and column)."""


def _norm(topic: str) -> str:
    """Topic name without leading slash (contract names are relative)."""
    return topic.lstrip("/")


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


@dataclass
class TopicData:
    """All messages of one topic: receive times (ns), deserialised messages, counts."""

    name: str  # contract name (after remap, no leading slash)
    recorded_name: str  # name as recorded in the bag
    msgtype: str
    expected: int  # count the bag declares (max of metadata.yaml and storage)
    t_ns: np.ndarray  # receive times, int64 ns, bag order (sorted)
    messages: list[Any]
    raw: list[bytes] | None = None

    @property
    def count(self) -> int:
        return len(self.t_ns)

    def rate_hz(self) -> float:
        """Achieved rate: (count - 1) intervals over the receive-time span (0 if < 2 messages)."""
        if self.count < 2 or self.t_ns[-1] == self.t_ns[0]:
            return 0.0
        return (self.count - 1) / ((self.t_ns[-1] - self.t_ns[0]) * 1e-9)


@dataclass
class BagData:
    """A completely read bag."""

    path: Path
    storage: str
    topics: dict[str, TopicData]
    metadata_counts: dict[str, int]  # recorded topic name -> count in metadata.yaml
    metadata_message_count: int
    reader_path: str  # "rosbags.Reader" | "storage-files" | "sqlite3-raw"
    notes: list[str] = field(default_factory=list)

    def __getitem__(self, topic: str) -> TopicData:
        try:
            return self.topics[_norm(topic)]
        except KeyError:
            raise KeyError(f"topic {topic!r} not in bag {self.path} (has {sorted(self.topics)})") from None

    def __contains__(self, topic: str) -> bool:
        return _norm(topic) in self.topics

    def counts(self) -> dict[str, int]:
        return {k: v.count for k, v in self.topics.items()}


@dataclass
class _ConnInfo:
    topic: str  # recorded
    msgtype: str
    msgdef_format: str  # "msg" | "idl" | ""
    msgdef: str


def _metadata(path: Path) -> dict[str, Any]:
    meta_file = path / "metadata.yaml"
    if not meta_file.exists():
        raise BagReadError(f"{path}: no metadata.yaml (not a rosbag2 directory, or the recorder "
                           "was killed before closing the bag)")
    data = safe_load_file(meta_file)
    try:
        return data["rosbag2_bagfile_information"]
    except (KeyError, TypeError):
        raise BagReadError(f"{meta_file}: missing 'rosbag2_bagfile_information'") from None


def _storage_files(path: Path, info: Mapping[str, Any]) -> list[Path]:
    files = [path / Path(p).name for p in info.get("relative_file_paths", [])]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise BagReadError(f"{path}: storage files listed in metadata.yaml are missing: {missing}")
    if info.get("compression_mode", "") not in ("", None, "none", "NONE"):
        # rosbags handles zstd file/message compression only through the directory reader.
        pass
    return files


def _conn_info(conn) -> _ConnInfo:
    from rosbags.interfaces import MessageDefinitionFormat

    fmt = {MessageDefinitionFormat.MSG: "msg", MessageDefinitionFormat.IDL: "idl"}.get(conn.msgdef.format, "")
    return _ConnInfo(conn.topic, conn.msgtype, fmt, conn.msgdef.data)


def _iter_reader(path: Path, wanted: set[str] | None):
    """(connection info, time ns, raw bytes) of the wanted topics through a rosbags Reader on
    ``path`` (a bag directory or one storage file)."""
    from rosbags.rosbag2 import Reader

    reader = Reader(path)
    reader.open()
    try:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        infos = {c.id: _conn_info(c) for c in conns}
        for conn, t, raw in reader.messages(connections=conns) if conns else ():
            yield infos[conn.id], t, raw
    finally:
        reader.close()


def _iter_directory(path: Path, wanted: set[str] | None):
    """Tier 1: rosbags Reader on the directory (honours compression; the directory reader copies
    the storage files' definitions onto its connections)."""
    yield from _iter_reader(path, wanted)


def _iter_storage_files(files: Sequence[Path], wanted: set[str] | None):
    """Tier 2: rosbags Reader on each storage file (its own topic table / mcap channels)."""
    for f in files:
        yield from _iter_reader(f, wanted)


def _iter_sqlite_raw(files: Sequence[Path], wanted: set[str] | None):
    """Tier 3 (sqlite3 only): the ``topics``/``messages`` tables through the stdlib driver."""
    for f in files:
        if f.suffix != ".db3":
            raise BagReadError(f"raw fallback only reads sqlite3 files, not {f}")
        con = sqlite3.connect(f"file:{f}?mode=ro&immutable=1", uri=True)
        try:
            topics = {tid: (name, typ) for tid, name, typ in con.execute("SELECT id, name, type FROM topics")}
            defs: dict[str, tuple[str, str]] = {}
            try:
                for typ, enc, text in con.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"):
                    defs[typ] = ({"ros2msg": "msg", "ros2idl": "idl"}.get(enc, ""), text)
            except sqlite3.OperationalError:
                pass
            infos = {tid: _ConnInfo(name, typ, *defs.get(typ, ("", ""))) for tid, (name, typ) in topics.items()
                     if wanted is None or name in wanted}
            for tid, t, raw in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"):
                if tid in infos:
                    yield infos[tid], int(t), bytes(raw)
        finally:
            con.close()


def _storage_counts(files: Sequence[Path], storage: str) -> dict[str, int]:
    """Per-topic message counts the storage files declare (sqlite COUNT, mcap statistics)."""
    from rosbags.rosbag2 import Reader

    counts: dict[str, int] = {}
    for f in files:
        try:
            with Reader(f) as r:
                for c in r.connections:
                    counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        except Exception:  # noqa: BLE001 - a storage we cannot open is reported by the reading tiers
            continue
    return counts


def _register_types(typestore, infos: Iterable[_ConnInfo]) -> None:
    """Add message types the Jazzy typestore lacks from the definitions stored in the bag."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    typs: dict[str, Any] = {}
    for info in infos:
        if info.msgtype in typestore.fielddefs or not info.msgdef:
            continue
        if info.msgdef_format == "msg":
            typs.update(get_types_from_msg(info.msgdef, info.msgtype))
        elif info.msgdef_format == "idl":
            sep = "=" * 80 + "\n"
            if info.msgdef.startswith(f"{sep}IDL: "):
                for block in info.msgdef.split(sep)[1:]:
                    _hdr, idl = block.split("\n", 1)
                    typs.update(get_types_from_idl(idl))
            else:
                typs.update(get_types_from_idl(info.msgdef))
    new = {k: v for k, v in typs.items() if k not in typestore.fielddefs}
    if new:
        typestore.register(new)


def read_bag(path: str | Path, topics: Iterable[str] | None = None, remap: Mapping[str, str] | None = None,
             *, keep_raw: bool = False, deserialize: bool = True) -> BagData:
    """Read a rosbag2 directory (sqlite3 or mcap, from ``metadata.yaml``) completely.

    Args:
        path: bag directory.
        topics: topics to read (contract or recorded names, leading '/' optional); None = all.
        remap: recorded topic name -> contract name (leading '/' tolerated either way).
        keep_raw: also keep each message's CDR bytes.
        deserialize: deserialise messages (types from the Jazzy typestore, or from the definitions
            stored in the bag); False keeps only raw bytes and times.

    Raises:
        BagReadError: the bag declares more messages than every reading path produced (the message
            lists expected vs read per topic), a type cannot be deserialised, or no metadata.yaml.
    """
    path = Path(path)
    info = _metadata(path)
    storage = str(info.get("storage_identifier", ""))
    files = _storage_files(path, info)
    remap_n = {_norm(k): _norm(v) for k, v in (remap or {}).items()}
    inverse = {v: k for k, v in remap_n.items()}

    meta_counts: dict[str, int] = {}
    meta_types: dict[str, str] = {}
    for entry in info.get("topics_with_message_count", []) or []:
        tm = entry["topic_metadata"]
        meta_counts[tm["name"]] = meta_counts.get(tm["name"], 0) + int(entry.get("message_count", 0))
        meta_types[tm["name"]] = tm["type"]

    store_counts = _storage_counts(files, storage)
    recorded = set(meta_counts) | set(store_counts)
    if topics is None:
        wanted = None
    else:
        wanted = set()
        for t in topics:
            n = _norm(t)
            cands = {n, inverse.get(n, n)}
            hit = {r for r in recorded if _norm(r) in cands}
            if not hit:
                raise BagReadError(f"{path}: topic {t!r} not in bag (recorded: {sorted(recorded)})")
            wanted |= hit
    expected = {t: max(meta_counts.get(t, 0), store_counts.get(t, 0))
                for t in recorded if wanted is None or t in wanted}

    tiers = [("rosbags.Reader", lambda: _iter_directory(path, wanted)),
             ("storage-files", lambda: _iter_storage_files(files, wanted))]
    if storage == "sqlite3":
        tiers.append(("sqlite3-raw", lambda: _iter_sqlite_raw(files, wanted)))
    notes: list[str] = []
    attempts: list[str] = []
    result = None
    for tier_name, make_iter in tiers:
        try:
            got: dict[str, tuple[_ConnInfo, list[int], list[bytes]]] = {}
            for cinfo, t, raw in make_iter():
                slot = got.get(cinfo.topic)
                if slot is None:
                    slot = got[cinfo.topic] = (cinfo, [], [])
                slot[1].append(t)
                slot[2].append(bytes(raw))
        except BagReadError:
            raise
        except Exception as exc:  # noqa: BLE001 - try the next tier, report all at the end
            attempts.append(f"{tier_name}: error {type(exc).__name__}: {exc}")
            continue
        short = {t: (n, len(got[t][1]) if t in got else 0) for t, n in expected.items()
                 if (len(got[t][1]) if t in got else 0) < n}
        if not short:
            result = (tier_name, got)
            break
        attempts.append(f"{tier_name}: short on " + ", ".join(
            f"{t} expected {n} read {r}" for t, (n, r) in sorted(short.items())))
    if result is None:
        raise BagReadError(f"{path}: could not read the bag completely; " + "; ".join(attempts))
    tier_name, got = result
    notes.extend(attempts)
    if attempts:
        notes.append(f"read completely through {tier_name}")
    for t, n in expected.items():
        r = len(got[t][1]) if t in got else 0
        if r > meta_counts.get(t, 0) and t in meta_counts:
            notes.append(f"{t}: read {r} > metadata.yaml count {meta_counts[t]} (stale metadata)")

    typestore = _typestore() if deserialize else None
    if typestore is not None:
        _register_types(typestore, [g[0] for g in got.values()])
    out: dict[str, TopicData] = {}
    for rec_name in sorted(expected):
        cinfo, ts, raws = got.get(rec_name, (_ConnInfo(rec_name, meta_types.get(rec_name, ""), "", ""), [], []))
        name = remap_n.get(_norm(rec_name), _norm(rec_name))
        order = np.argsort(np.asarray(ts, dtype=np.int64), kind="stable")
        t_ns = np.asarray(ts, dtype=np.int64)[order]
        raws = [raws[i] for i in order]
        msgs: list[Any] = []
        if typestore is not None and raws:
            if cinfo.msgtype not in typestore.fielddefs:
                raise BagReadError(f"{path}: cannot deserialise {rec_name} ({cinfo.msgtype}): the type is "
                                   "neither in the Jazzy typestore nor defined in the bag "
                                   f"({len(raws)} messages); pass topics= or deserialize=False")
            des = typestore.deserialize_cdr
            try:
                msgs = [des(r, cinfo.msgtype) for r in raws]
            except Exception as exc:  # noqa: BLE001
                raise BagReadError(f"{path}: deserialising {rec_name} ({cinfo.msgtype}) failed after "
                                   f"{len(msgs)} of {len(raws)} messages: {exc}") from exc
        if name in out:
            raise BagReadError(f"{path}: remap makes two recorded topics map to {name!r}")
        out[name] = TopicData(name, rec_name, cinfo.msgtype or meta_types.get(rec_name, ""),
                              expected[rec_name], t_ns, msgs, raws if keep_raw else None)
    return BagData(path, storage, out, meta_counts, int(info.get("message_count", 0)), tier_name, notes)


# --------------------------------------------------------------------------------------------
# JointState tables and recordings
# --------------------------------------------------------------------------------------------


def joint_state_table(bag: BagData, topic: str) -> dict[str, Any]:
    """JointState messages of ``topic`` as arrays.

    Returns a dict with ``names`` (joint order of first appearance), ``receive_ns`` and
    ``stamp_ns`` (int64, per message), ``time_ns`` (stamp if nonzero else receive time) and
    ``position``/``velocity``/``effort`` arrays of shape (messages, joints) in rad, rad/s, N·m
    (NaN where a message omits a joint or a field array is empty).
    """
    td = bag[topic]
    if td.msgtype != JOINT_STATE:
        raise ValueError(f"{topic}: type {td.msgtype}, expected {JOINT_STATE}")
    names: list[str] = []
    index: dict[str, int] = {}
    for m in td.messages:
        for n in m.name:
            if n not in index:
                index[n] = len(names)
                names.append(n)
    n_msg, n_j = len(td.messages), len(names)
    arrays = {f: np.full((n_msg, n_j), np.nan) for f in FIELDS}
    stamp = np.zeros(n_msg, dtype=np.int64)
    for i, m in enumerate(td.messages):
        stamp[i] = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
        cols = [index[n] for n in m.name]
        for f in FIELDS:
            vals = np.asarray(getattr(m, f), dtype=float)
            if len(vals) == len(cols) and len(cols):
                arrays[f][i, cols] = vals
            elif len(vals):
                k = min(len(vals), len(cols))
                arrays[f][i, cols[:k]] = vals[:k]
    time_ns = np.where(stamp != 0, stamp, td.t_ns)
    return {"names": names, "receive_ns": td.t_ns.copy(), "stamp_ns": stamp, "time_ns": time_ns, **arrays}


def _zoh(t_src: np.ndarray, y: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(t_src, t_grid, side="right") - 1
    out = y[np.clip(idx, 0, len(y) - 1)].astype(float)
    out[idx < 0] = np.nan
    return out


def _linear(t_src: np.ndarray, y: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.sum() == 0:
        return np.full(len(t_grid), np.nan)
    if ok.sum() == 1:
        return np.full(len(t_grid), y[ok][0])
    return np.interp(t_grid, t_src[ok], y[ok])


def _monotone(time_ns: np.ndarray) -> np.ndarray:
    """Indices sorting the samples by time, dropping exact duplicate times (keeps the last)."""
    order = np.argsort(time_ns, kind="stable")
    t = time_ns[order]
    keep = np.ones(len(t), dtype=bool)
    keep[:-1] = t[1:] != t[:-1]
    return order[keep]


#: a gap in a topic's stamps longer than this many grid periods is a bad span (a catch-up of the
#: device, up to plant_sim's max_catchup_steps = 3 periods, is not)
STAMP_GAP_PERIODS = 5.0
#: gap events of the device (diagnostics ``gaps``) that overlap or touch (within this, s) are one span
GAP_MERGE_S = 1e-6
#: a gap bound within this of a sample stamp (ns) is that sample's time. The device logs a gap at
#: the device time of a sample as float seconds since the epoch (``SimulatedDevice``'s ``t0_s``,
#: printed with nine decimals), whose resolution there is 2.4e-7 s: read back, a one-period gap
#: from sample k to sample k+1 ended up to about 0.1 us after sample k+1's stamp, so that sample
#: counted as inside the span and was cut (a live bag under two CPU hogs: 893 such spans, 2,876
#: rows cut, refused). 1 us is 4x that resolution and a thousandth of a 1 kHz period.
GAP_SNAP_NS = 1_000


def _s_to_ns(text: str) -> int:
    """Decimal seconds (text, as the diagnostics carry them) -> integer ns, exactly."""
    return int((Decimal(text.strip()) * 1_000_000_000).to_integral_value(rounding=ROUND_HALF_EVEN))


def _snap_ns(t_ns: int, stamps_ns: np.ndarray | None) -> int:
    """``t_ns``, or the nearest of the sorted ``stamps_ns`` when within :data:`GAP_SNAP_NS`."""
    if stamps_ns is None or not len(stamps_ns):
        return t_ns
    i = int(np.searchsorted(stamps_ns, t_ns))
    best = t_ns
    for j in (i - 1, i):
        if 0 <= j < len(stamps_ns) and abs(int(stamps_ns[j]) - t_ns) <= GAP_SNAP_NS:
            if best == t_ns or abs(int(stamps_ns[j]) - t_ns) < abs(best - t_ns):
                best = int(stamps_ns[j])
    return best


def _device_gaps(path: Path, remap: Mapping[str, str] | None, t0_ns: int | None = None,
                 t_end_ns: int | None = None,
                 stamps_ns: np.ndarray | None = None) -> tuple[list[tuple[float, float, str]], str]:
    """Gap events the devices logged in ``diagnostics`` (values ``gaps``: ``t0:t1:reason;...`` in
    device-clock seconds, from plant_sim and from the driver's emulated device), their bounds read
    as integer ns and snapped to the sample stamps ``stamps_ns`` (sorted, ns) within
    :data:`GAP_SNAP_NS`; those that start within the recording (0 <= start - ``t0_ns`` <=
    ``t_end_ns``: a drop logged at device time t happened after the sample stamped t), merged per
    source within :data:`GAP_MERGE_S`; returned in s from ``t0_ns`` (from the epoch when None), and
    how the diagnostics were found ("recorded", "not recorded"). Selecting events before merging
    keeps a span's step count to the drops inside the recording (merged first, a span across the
    recording's start or end counted the drops outside it too)."""
    info = _metadata(path)
    names = {_norm(e["topic_metadata"]["name"]) for e in info.get("topics_with_message_count", []) or []}
    inverse = {_norm(v): _norm(k) for k, v in (remap or {}).items()}
    if "diagnostics" not in names and inverse.get("diagnostics") not in names:
        return [], "not recorded"
    bag = read_bag(path, topics=["diagnostics"], remap=remap)
    base = 0 if t0_ns is None else int(t0_ns)
    merge_ns = int(round(GAP_MERGE_S * 1e9))
    events: dict[str, list[tuple[int, int, int, str]]] = {}
    for m in bag["diagnostics"].messages:
        for st in m.status:
            for kv in st.values:
                if kv.key != "gaps" or not kv.value:
                    continue
                for item in kv.value.split(";"):
                    a, b, reason = item.split(":", 2)
                    g0, g1 = _snap_ns(_s_to_ns(a), stamps_ns), _snap_ns(_s_to_ns(b), stamps_ns)
                    if t0_ns is not None and not 0 <= g0 - base <= (math.inf if t_end_ns is None else t_end_ns):
                        continue
                    kind, _, n = reason.partition(":")
                    steps = int(n) if kind == "dropped_steps" and n.isdigit() else 0
                    events.setdefault(st.name, []).append((g0 - base, g1 - base, steps, reason))
    spans: list[tuple[float, float, str]] = []
    for source, evs in events.items():
        if not evs:
            continue
        evs.sort()
        cur = None
        for g0, g1, steps, reason in evs:
            if cur is not None and g0 - cur[1] <= merge_ns:
                cur = [cur[0], max(cur[1], g1), cur[2] + steps, cur[3] + 1, cur[4]]
            else:
                if cur is not None:
                    spans.append(_gap_span(source, cur[0] * 1e-9, cur[1] * 1e-9, *cur[2:]))
                cur = [g0, g1, steps, 1, reason]
        spans.append(_gap_span(source, cur[0] * 1e-9, cur[1] * 1e-9, *cur[2:]))
    return spans, "recorded"


def _gap_span(source: str, t0: float, t1: float, steps: int, events: int, reason: str) -> tuple[float, float, str]:
    what = (f"dropped {steps} steps (device clock slowed by {steps} periods)" if steps
            else reason) + ("" if events == 1 else f" in {events} events")
    return (t0, t1, f"{source}: {what}")


def _skipped_samples(name: str, time_ns: np.ndarray, period_ns: float, t0_ns: int) -> list[tuple[float, float, str]]:
    """Spans where a topic's stamps skip one or more grid periods but do not pause long enough to be
    a stall (a step of more than 1.5 and at most :data:`STAMP_GAP_PERIODS` periods), in s from
    ``t0_ns``: the grid rows inside are interpolated from the messages at the ends. Of the
    measurements these are holes too (:func:`recording_from_bag`): a live bag under two CPU hogs
    (multi process) had 3,100 such rows in 2,395 skips (11.8 % of 26,311: device samples
    superseded in the driver's keep-last-1 hardware link, and catch-up runs that produce one sample
    for several steps), on which the measured current, a step every period, read the line between
    its neighbours and was scored as measured: the measured effort one period later matched the
    device's report on 94.0 % of the rows, on 99.996 % of the others."""
    d = np.diff(time_ns.astype(np.int64))
    out = []
    for i in np.flatnonzero((d > 1.5 * period_ns) & (d <= STAMP_GAP_PERIODS * period_ns)):
        k = int(round(d[i] / period_ns)) - 1
        out.append(((time_ns[i] - t0_ns) * 1e-9, (time_ns[i + 1] - t0_ns) * 1e-9,
                    f"{name}: {k} sample(s) skipped (interpolated)"))
    return out


def _stamp_spans(name: str, time_ns: np.ndarray, period_ns: float, t0_ns: int) -> list[tuple[float, float, str]]:
    """Spans where a topic's stamps go backwards (a clock jump) or pause longer than
    :data:`STAMP_GAP_PERIODS` periods (a stall), in s from ``t0_ns``."""
    out = []
    d = np.diff(time_ns.astype(np.int64))
    for i in np.flatnonzero(d < 0):
        out.append(((time_ns[i + 1] - t0_ns) * 1e-9, (time_ns[i] - t0_ns) * 1e-9,
                    f"{name}: stamps jump back {-d[i] * 1e-6:.3f} ms (clock jump)"))
    for i in np.flatnonzero(d > STAMP_GAP_PERIODS * period_ns):
        out.append(((time_ns[i] - t0_ns) * 1e-9, (time_ns[i + 1] - t0_ns) * 1e-9,
                    f"{name}: no message for {d[i] * 1e-6:.1f} ms (stall)"))
    return out


#: the sample period of a topic whose stamps skip samples: the shortest step (to 1 us) that makes up
#: at least this share of the steps, when it is shorter than the median step
PERIOD_MODE_SHARE = 0.1


def _sample_period_ns(time_ns: np.ndarray) -> float:
    """The period of the samples behind ``time_ns`` (sorted stamps, ns): the median step, unless
    the stamps skip samples so often that the median is a multiple of the device's period. A live
    bag under two CPU hogs had ``joint_states`` stamps on the device's 1 ms grid with 85 % of the
    samples missing (the driver's latest-value hardware link): median step 7 ms, the 1 ms step
    15 % of the steps (jittered receive times spread over many 1 us bins, none holding 10 %). On the median grid the holes were interpolated silently and too
    short (< 5 grid periods) to be named as stalls; on the device period they are (a hole longer
    than :data:`STAMP_GAP_PERIODS` periods is a bad span, and fewer messages than grid samples is
    reported by the data check)."""
    d = np.diff(time_ns.astype(np.int64))
    d = d[d > 0]
    if not d.size:
        return 0.0
    med = float(np.median(d))
    steps, counts = np.unique(np.rint(d / 1000.0).astype(np.int64), return_counts=True)
    common = np.flatnonzero((counts >= PERIOD_MODE_SHARE * d.size) & (steps > 0))
    if common.size:
        p = float(steps[common[0]]) * 1000.0  # the shortest common step
        if p < 0.75 * med:
            return float(np.median(d[np.abs(d - p) <= 500]))
    return med


def _recorded_topics(path: Path, remap: Mapping[str, str] | None) -> set[str]:
    """Contract names (after ``remap``, no leading '/') of the topics ``metadata.yaml`` lists."""
    info = _metadata(path)
    remap_n = {_norm(k): _norm(v) for k, v in (remap or {}).items()}
    names = {_norm(e["topic_metadata"]["name"]) for e in info.get("topics_with_message_count", []) or []}
    return {remap_n.get(n, n) for n in names}


def _device_sync(path: Path, remap: Mapping[str, str] | None) -> str | None:
    """The plant's stepping mode from its diagnostics (value ``sync`` of the status that also
    carries ``sync_latched_setpoints``: ``command``, ``clock`` or ``lockstep``); None when not recorded
    or not one mode throughout."""
    if "diagnostics" not in _recorded_topics(path, remap):
        return None
    bag = read_bag(path, topics=["diagnostics"], remap=remap)
    modes = set()
    for m in bag["diagnostics"].messages:
        for st in m.status:
            vals = {kv.key: kv.value for kv in st.values}
            if "sync" in vals and "sync_latched_setpoints" in vals:
                modes.add(vals["sync"])
    return modes.pop() if len(modes) == 1 else None


#: which of several driver set-points stamped with one device time the plant stepped with, by the
#: plant's ``sync`` mode (see :func:`recording_from_bag`); absent: the last (the previous reading)
SETPOINT_RULE = {"command": "first", "clock": "last", "lockstep": "last"}


def _per_stamp(time_ns: np.ndarray, keep: str) -> np.ndarray:
    """Indices sorting messages by time with one per distinct time: the ``first`` or ``last`` in
    bag (receive) order, which is the publisher's order."""
    order = np.argsort(time_ns, kind="stable")
    t = time_ns[order]
    sel = np.ones(len(t), dtype=bool)
    if keep == "first":
        sel[1:] = t[1:] != t[:-1]
    else:
        sel[:-1] = t[1:] != t[:-1]
    return order[sel]


def _ambiguous_stamps(time_ns: np.ndarray, values: np.ndarray) -> tuple[int, int]:
    """(stamps carrying two or more different value rows, distinct stamps) of a topic."""
    order = np.argsort(time_ns, kind="stable")
    t, v = time_ns[order], values[order]
    same_t = t[1:] == t[:-1]
    diff_v = np.any(np.abs(v[1:] - v[:-1]) > 0, axis=1) & np.all(np.isfinite(v[1:]) & np.isfinite(v[:-1]), axis=1)
    starts = np.flatnonzero(np.concatenate(([True], ~same_t)))
    grp = np.cumsum(np.concatenate(([True], ~same_t))) - 1
    amb = np.zeros(len(starts), dtype=bool)
    amb[grp[1:][same_t & diff_v]] = True
    return int(amb.sum()), int(len(starts))


def recording_from_bag(path: str | Path, remap: Mapping[str, str] | None = None,
                       topics: Sequence[str] = ("joint_states", "motor_driver/applied"),
                       rate_hz: float | None = None,
                       zoh_topics: Sequence[str] = DEFAULT_ZOH_TOPICS, *,
                       prefer_device_applied: bool = True) -> Recording:
    """A :class:`Recording` on a uniform grid from JointState topics of a bag.

    Channels ``<topic>/<joint>/<field>``. The grid spans the first topic (``joint_states``) with its
    median period (or ``1/rate_hz``), starting no earlier than the first message of every topic so
    no channel starts undefined. Topics in ``zoh_topics`` (inputs) are zero-order held; the others
    (measurements) are linearly interpolated. ``meta`` holds ``bag_path``, ``t0_ns`` (epoch of
    t = 0), per-topic ``counts``, ``rates_hz`` (achieved, receive times), ``time_base`` (how many
    messages used the header stamp) and ``grid_period_s``.

    One clock: the stack stamps measurements (``joint_states``) and applied torques
    (``motor_driver/applied``) with the device clock, so the topics align by their stamps. What
    says whether they can be trusted, for a check to refuse or cut:

    - ``meta["topic_time_ranges"]``: ``{topic: (first, last)}`` message time of each topic (s, on
      the recording's axis: from ``t0_ns``); topics on different clocks show as ranges that do not
      coincide;
    - ``meta["bad_spans"]``: ``[(t0_s, t1_s, reason), ...]`` on the same axis, sorted: the device's
      own gap log from ``diagnostics`` (periods it could not run in real time, merged within
      :data:`GAP_MERGE_S`; the device clock slowed there, its samples stay consistent), and per
      topic stamps that jump back (clock jump) or pause longer than :data:`STAMP_GAP_PERIODS` grid
      periods (stall); ``meta["diagnostics"]`` says whether diagnostics were recorded.
    - when the device's report is the input (below), two kinds of stall are not bad spans:
      ``meta["measurement_holes"]`` (same form): stalls of the measurements (``joint_states``, the
      grid's topic), and its shorter skips of one or more samples (:func:`_skipped_samples`).
      The input is known on every step there (the device's report, whose own stalls
      and lost reports stay bad spans), so the simulation through the hole is exact; only the
      measurement rows are missing, and the grid interpolates them (linear): the data check marks
      those rows not to be scored instead of cutting the recording. ``meta["comparison_stalls"]``:
      stalls of ``motor_driver/applied``, then kept only for comparison with the device's report
      (neither input nor scored), reported and never cut. Clock jumps of any topic stay bad spans.

    The model input (``meta["input"]``): the channels ``motor_driver/applied/<motor>/effort`` (N m,
    the name every model family reads) hold, by preference,

    1. ``plant_sim/applied`` when the bag has it (and ``prefer_device_applied``, and ``topics``
       asks for either applied topic; read in addition to ``motor_driver/applied``, or alone when
       the bag has only the device's): the simulated device's own report, per
       step event, of the torque it stepped with, stamped with the device time those steps started
       at, so held from stamp to stamp it is the plant's input exactly. ``meta["input"]`` also says
       how often the driver's own record agreed with it (``driver_match_last``, ``_first``: the
       share of the device's reports on which the driver's last / first set-point of the
       report's stamp equals what the device used). A report the bag lost is found by the sample
       it should have followed (``lost_reports``; a bad span from that sample to the next report:
       the input there is unknown);
    2. else ``motor_driver/applied``, the driver's writes, stamped with the device time of the
       sample it answered. A driver that writes again before the device's next sample leaves two
       or more set-points on one stamp, of which the device stepped with one: under
       ``plant_sim`` ``sync: command`` (from the bag's diagnostics) the first, which ran the due
       step on arrival (later ones were latched and overridden by the next sample's answer); under
       ``sync: clock`` the last one before the device's tick; unknown: the last. The rule used and
       the number of such stamps (``ambiguous_stamps`` of ``stamps``) are in ``meta["input"]``,
       which the data check reports: on those stamps the input is a guess.
    """
    path = Path(path)
    topics = [_norm(t) for t in topics]
    recorded = _recorded_topics(path, remap)
    device_source = (prefer_device_applied and DEVICE_APPLIED_TOPIC in recorded
                     and (DRIVER_APPLIED_TOPIC in topics or DEVICE_APPLIED_TOPIC in topics))
    if device_source:
        if DEVICE_APPLIED_TOPIC not in topics:
            topics.append(DEVICE_APPLIED_TOPIC)
        if DRIVER_APPLIED_TOPIC in topics and DRIVER_APPLIED_TOPIC not in recorded:
            topics.remove(DRIVER_APPLIED_TOPIC)  # the device's report alone is the input
    bag = read_bag(path, topics=topics, remap=remap)
    tables = {}
    for topic in topics:
        tab = joint_state_table(bag, topic)
        if len(tab["time_ns"]) < 2:
            raise ValueError(f"{path}: topic {topic} has {len(tab['time_ns'])} messages; need at least 2")
        tables[_norm(topic)] = tab
    base = tables[_norm(topics[0])]
    tb = base["time_ns"][_monotone(base["time_ns"])]
    start = max(int(tab["time_ns"].min()) for tab in tables.values())
    end = int(tb[-1])
    if end <= start:
        raise ValueError(f"{path}: topics do not overlap in time")
    period_ns = 1e9 / rate_hz if rate_hz else _sample_period_ns(tb)
    if not period_ns > 0:
        raise ValueError(f"{path}: cannot determine a grid period")
    n = int(math.floor((end - start) / period_ns + 1e-9)) + 1
    t0 = start
    # Work in integer ns relative to t0 so a sample exactly on a grid point is found exactly (ZOH).
    grid_ns = np.rint(np.arange(n) * period_ns).astype(np.int64)
    grid_s = grid_ns * 1e-9
    channels: dict[str, np.ndarray] = {}
    zoh = {_norm(z) for z in zoh_topics}
    input_meta: dict[str, Any] = {}
    rule = "last"
    if device_source or DRIVER_APPLIED_TOPIC in tables:
        drv = tables.get(DRIVER_APPLIED_TOPIC)
        amb, n_st = _ambiguous_stamps(drv["time_ns"], drv["effort"]) if drv is not None else (0, 0)
        if device_source:
            input_meta = {"topic": DEVICE_APPLIED_TOPIC, "rule": "device report (the set-point each step used)"}
        else:
            sync = _device_sync(path, remap)
            rule = SETPOINT_RULE.get(sync or "", "last")
            input_meta = {"topic": DRIVER_APPLIED_TOPIC, "device_sync": sync,
                          "rule": f"{rule} set-point per stamp (" + (f"plant sync: {sync}" if sync else
                                                                      "device stepping not recorded") + ")"}
        input_meta.update({"channels": f"{DRIVER_APPLIED_TOPIC}/<motor>/effort", "ambiguous_stamps": amb,
                           "stamps": n_st})
    for topic, tab in tables.items():
        if device_source and topic == DRIVER_APPLIED_TOPIC:
            continue  # the device's report replaces it (compared below)
        keep = (_per_stamp(tab["time_ns"], rule) if topic == DRIVER_APPLIED_TOPIC else _monotone(tab["time_ns"]))
        ts = tab["time_ns"][keep] - t0
        name = DRIVER_APPLIED_TOPIC if topic == DEVICE_APPLIED_TOPIC else topic
        for j, joint in enumerate(tab["names"]):
            for f in FIELDS:
                y = tab[f][keep, j]
                if not np.isfinite(y).any():
                    continue
                channels[f"{name}/{joint}/{f}"] = (_zoh if topic in zoh else _linear)(ts, y, grid_ns)
    if device_source and DRIVER_APPLIED_TOPIC in tables:
        input_meta.update(_driver_agreement(tables[DEVICE_APPLIED_TOPIC], tables[DRIVER_APPLIED_TOPIC]))
    meta = {
        "bag_path": str(Path(path).resolve()),
        "storage": bag.storage,
        "t0_ns": int(t0),
        "grid_period_s": period_ns * 1e-9,
        "counts": {t: bag[t].count for t in tables},
        "expected_counts": {t: bag[t].expected for t in tables},
        "rates_hz": {t: bag[t].rate_hz() for t in tables},
        "time_base": {t: {"header_stamp": int((tab["stamp_ns"] != 0).sum()),
                          "receive_time": int((tab["stamp_ns"] == 0).sum())} for t, tab in tables.items()},
        "zoh_topics": sorted(zoh & set(tables)),
        "reader_path": bag.reader_path,
        "notes": list(bag.notes),
        "input": input_meta,
    }
    meta["topic_time_ranges"] = {t: ((int(tab["time_ns"].min()) - t0) * 1e-9, (int(tab["time_ns"].max()) - t0) * 1e-9)
                                 for t, tab in tables.items()}
    meta["stamp_clock_ratio"] = _stamp_clock_ratios(tables)
    spans = []
    holes: list[tuple[float, float, str]] = []  # measurement rows missing, the input known through them
    comparison: list[tuple[float, float, str]] = []  # stalls of a topic the analysis does not use
    for t, tab in tables.items():
        role = _topic_role(t, device_source, base_topic=_norm(topics[0]))
        for sp in _stamp_spans(t, tab["time_ns"], period_ns, t0):
            stall = sp[2].endswith("(stall)")
            if role == "comparison":
                comparison.append(sp)  # neither input nor scored: says nothing about the data used
            elif role == "measurement" and stall:
                holes.append(sp)
            else:
                spans.append(sp)
        if role == "measurement":  # shorter skips too: interpolated rows are not measurements
            holes += _skipped_samples(t, tab["time_ns"], period_ns, t0)
    t_end = float(grid_s[-1])
    # snap targets: the samples received and the grid (a gap's end is the device's next step, whose
    # sample may never have reached the bag)
    gaps, meta["diagnostics"] = _device_gaps(Path(path), remap, int(t0), int(grid_ns[-1]),
                                             np.unique(np.concatenate([tb, t0 + grid_ns])))
    spans += gaps
    if device_source:
        lost, more = _lost_reports(tables[DEVICE_APPLIED_TOPIC]["time_ns"], tb, period_ns, t0)
        spans += more
        input_meta["lost_reports"] = lost
        holes = _report_skips(holes, tables[DEVICE_APPLIED_TOPIC]["time_ns"], period_ns, t0)
    def clip(sp: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
        return sorted((max(0.0, a), min(t_end, b), r) for a, b, r in sp if b >= 0.0 and a <= t_end)

    meta["bad_spans"] = clip(spans)
    meta["measurement_holes"] = clip(holes)
    meta["comparison_stalls"] = clip(comparison)
    return Recording(grid_s, channels, source=str(path), meta=meta)


def _stamp_clock_ratios(tables: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """Per topic whose messages all carry header stamps: the stamps' span over the receive times'
    span (first to last message). 1 when the stamping clock runs with the recorder's; the
    recording's time axis is the stamps, so a ratio r scales every time-derived value (a 500 Hz
    stream stamped as 1 kHz: r = 0.5, fitted inertia x 1/r^2 = 4, viscous friction x 2)."""
    out: dict[str, float] = {}
    for t, tab in tables.items():
        st, rc = np.asarray(tab["stamp_ns"]), np.asarray(tab["receive_ns"])
        if len(st) < 2 or not (st != 0).all():
            continue
        span_r = float(rc.max() - rc.min())
        if span_r > 0:
            out[t] = float(st.max() - st.min()) / span_r
    return out


def _topic_role(topic: str, device_source: bool, base_topic: str = "joint_states") -> str:
    """What a topic is to the analysis, for its stamp pauses: ``comparison`` (the driver's
    ``motor_driver/applied`` when the device's report is the input: kept only to compare with it),
    ``measurement`` (``joint_states``, the grid's topic, when the device's complete report is the
    input: a pause there is missing measurement rows on a known input, see
    :func:`recording_from_bag`), else ``input`` (a pause breaks the experiment: a bad span)."""
    if device_source and topic == DRIVER_APPLIED_TOPIC:
        return "comparison"
    if device_source and topic == base_topic and topic not in (DRIVER_APPLIED_TOPIC, DEVICE_APPLIED_TOPIC):
        return "measurement"
    return "input"


def _report_skips(holes: list[tuple[float, float, str]], report_ns: np.ndarray, period_ns: float,
                  t0_ns: int) -> list[tuple[float, float, str]]:
    """``holes`` (measurement stalls, s from ``t0_ns``) with the device reports' steps of more than
    1.5 periods inside each named in its reason. Outside a hole a lost report is found by the
    sample it should have followed (:func:`_lost_reports`); inside one there is no sample, and a
    step of two or three periods between reports is a catch-up run of the device (one report for
    several steps) or a lost report: the bag cannot tell them apart, so the reason says so."""
    rep = np.unique(report_ns).astype(np.int64)
    out = []
    for a, b, r in holes:
        lo, hi = t0_ns + int(round(a * 1e9)), t0_ns + int(round(b * 1e9))
        inside = rep[np.searchsorted(rep, lo, side="left"):np.searchsorted(rep, hi, side="right")]
        k = int(np.sum(np.diff(inside) > 1.5 * period_ns)) if inside.size > 1 else 0
        if inside.size < 2:
            r += "; no device report inside (the input there is the report before it, held)"
        elif k:
            r += (f"; {k} step(s) of 2+ periods between the device's reports inside (a catch-up run or "
                  "a lost report: not told apart without samples)")
        out.append((a, b, r))
    return out


def _lost_reports(report_ns: np.ndarray, sample_ns: np.ndarray, period_ns: float,
                  t0_ns: int) -> tuple[int, list[tuple[float, float, str]]]:
    """Device reports (``plant_sim/applied``) the bag lost, located by the samples: the device's
    clock only advances by steps, so after every sample (stamp s) its next steps start at s and
    their report is stamped s; a sample stamp strictly between the first and last report with no
    report is a lost one, and the input from there to the next report is unknown. Returns the
    count and the spans (s from ``t0_ns``, starting half a period before the sample so that its
    row, whose held input is the unknown one, is cut; merged per following report)."""
    rep = np.unique(report_ns)
    smp = np.unique(sample_ns)
    if rep.size < 2:
        return 0, []
    inside = smp[(smp > rep[0]) & (smp < rep[-1])]
    lost = inside[~np.isin(inside, rep)]
    if not lost.size:
        return 0, []
    nxt = rep[np.searchsorted(rep, lost)]
    spans = []
    for b in np.unique(nxt):
        here = lost[nxt == b]
        a = int(here[0])
        spans.append(((a - t0_ns - 0.5 * period_ns) * 1e-9, (int(b) - t0_ns) * 1e-9,
                      f"{DEVICE_APPLIED_TOPIC}: {here.size} report(s) lost (the input from "
                      f"{(a - t0_ns) * 1e-9:.6f} s to the next report unknown)"))
    return int(lost.size), spans


def _driver_agreement(dev: dict[str, Any], drv: dict[str, Any]) -> dict[str, Any]:
    """How the driver's record matches the device's report: for every device report (a run of
    steps, stamped at its start) whose stamp the driver also stamped, whether the driver's first /
    last set-point of that stamp equals the torques the device used (exactly: both carry the same
    float, K_t x current = torque / K_t x K_t up to rounding, so within 1e-9 relative)."""
    dn = [n for n in ("motor_right", "motor_left") if n in dev["names"] and n in drv["names"]]
    if not dn:
        return {}
    dv = dev["effort"][:, [dev["names"].index(n) for n in dn]]
    rv = drv["effort"][:, [drv["names"].index(n) for n in dn]]
    out: dict[str, Any] = {"device_reports": int(len(dev["time_ns"]))}
    for keep in ("first", "last"):
        idx = _per_stamp(drv["time_ns"], keep)
        t_drv = drv["time_ns"][idx]
        pos = np.searchsorted(t_drv, dev["time_ns"])
        hit = (pos < len(t_drv)) & (t_drv[np.clip(pos, 0, len(t_drv) - 1)] == dev["time_ns"])
        a = dv[hit]
        b = rv[idx][pos[hit]]
        same = np.all(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(a)), axis=1)
        out["driver_stamped"] = int(hit.sum())
        out[f"driver_match_{keep}"] = float(same.mean()) if same.size else None
    return out


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------


def write_csv(recording: Recording, path: str | Path) -> Path:
    """Write ``t`` (s) and every channel as columns, full double precision; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(recording.channels)
    cols = [np.asarray(recording.t, dtype=float)] + [np.asarray(recording.channels[k], dtype=float) for k in names]
    for k, c in zip(["t", *names], cols):
        if c.shape != cols[0].shape:
            raise ValueError(f"channel {k} has {c.shape} samples, t has {cols[0].shape}")
    data = np.column_stack(cols) if cols[0].size else np.zeros((0, len(cols)))
    with path.open("w", newline="") as fh:
        fh.write(",".join(["t", *names]) + "\n")
        np.savetxt(fh, data, fmt="%.17g", delimiter=",")
    return path


def read_csv(path: str | Path) -> Recording:
    """Read a CSV written by :func:`write_csv` (or by hand): header ``t,<topic>/<joint>/<field>,...``.

    Cells parse as floats (``nan``/``inf`` are values, for :mod:`shoulder_ros.analysis.data_check`
    to judge). Errors are one line naming the file, its line, the column and the data row (0-based,
    as in the Recording) with its time when known.

    Raises:
        CsvFormatError: no ``t`` column, duplicate columns, wrong number of cells, a non-numeric
            or empty cell, or time not finite or not strictly increasing.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = [(i + 1, r) for i, r in enumerate(csv.reader(fh))]
    except UnicodeDecodeError as exc:
        raise CsvFormatError(f"{path}: not a text CSV file ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise CsvFormatError(f"{path}: malformed CSV: {exc}") from None
    rows = [(ln, r) for ln, r in rows if r and not (len(r) == 1 and not r[0].strip()) and not r[0].startswith("#")]
    if not rows:
        raise CsvFormatError(f"{path}: empty file (no header line)")
    hdr_line, header = rows[0]
    header = [h.strip() for h in header]
    if "t" not in header:
        raise CsvFormatError(f"{path}:{hdr_line}: no 't' column in header {header}")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise CsvFormatError(f"{path}:{hdr_line}: duplicate columns {dup}")
    ti = header.index("t")
    body = rows[1:]

    def at(r: int) -> str:  # "row r, t=... s" for a data row whose time cell parses
        try:
            return f"row {r}, t={float(body[r][1][ti]):.6g} s"
        except (ValueError, IndexError):
            return f"row {r}"

    for r, (ln, row) in enumerate(body):
        if len(row) != len(header):
            raise CsvFormatError(f"{path}:{ln}: {len(row)} cells, header has {len(header)} ({at(r)})")
    try:  # fast path: numpy parses every cell at once
        data = np.array([row for _ln, row in body], dtype=float).reshape(len(body), len(header))
    except ValueError:
        data = None
    if data is None:  # find the first bad cell, in file order
        data = np.empty((len(body), len(header)))
        for r, (ln, row) in enumerate(body):
            for c, cell in enumerate(row):
                try:
                    data[r, c] = float(cell)
                except ValueError:
                    what = "empty cell" if not cell.strip() else f"non-numeric cell {cell!r}"
                    raise CsvFormatError(f"{path}:{ln}: column {header[c]!r}: {what} ({at(r)})") from None
    t = data[:, ti]
    if not np.isfinite(t).all():
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise CsvFormatError(f"{path}:{body[bad][0]}: column 't': non-finite time {t[bad]} (row {bad})")
    d = np.diff(t)
    if (d <= 0).any():
        bad = int(np.flatnonzero(d <= 0)[0]) + 1
        what = "repeated" if d[bad - 1] == 0 else "goes back (a time reset: two runs joined?)"
        raise CsvFormatError(f"{path}:{body[bad][0]}: column 't': time not strictly increasing "
                             f"({float(t[bad - 1])!r} then {float(t[bad])!r}: {what}; row {bad})")
    channels = {h: data[:, c].copy() for c, h in enumerate(header) if c != ti}
    meta: dict[str, Any] = {"csv_path": str(path.resolve())}
    if body and body[-1][0] - body[0][0] == len(body) - 1:
        meta["csv_first_data_line"] = int(body[0][0])  # line of row k = this + k
    return Recording(t.copy(), channels, source=str(path), meta=meta)


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def _default_qos(depth: int = 1000):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


class BagWriter:
    """Write a rosbag2 directory (metadata version 8 = Jazzy, cdr, offered QoS recorded).

    Use as a context manager; the bag is closed (metadata.yaml written, data committed) on exit even
    when the block raises, so whatever was written stays readable. Topic names get a leading '/'.
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3", *, version: int = 8, qos_depth: int = 1000):
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in ("sqlite3", "mcap"):
            raise ValueError(f"storage must be 'sqlite3' or 'mcap', not {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self._writer = Writer(self.path, version=version,
                              storage_plugin=StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP)
        self._typestore = _typestore()
        self._qos = _default_qos(qos_depth)
        self._conns: dict[str, Any] = {}
        self._counts: dict[str, int] = {}
        self._js_cls = None
        self._open = False
        self._closed = False

    # lifecycle -------------------------------------------------------------------------------
    def open(self) -> "BagWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer.open()
        self._open = True
        return self

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._open and not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (names as given to :meth:`add_topic`, leading '/')."""
        return dict(self._counts)

    # topics ----------------------------------------------------------------------------------
    @staticmethod
    def _name(name: str) -> str:
        return "/" + name.lstrip("/")

    def add_topic(self, name: str, msgtype: str):
        """Register ``name`` with ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``); returns the connection."""
        key = self._name(name)
        if key in self._conns:
            conn = self._conns[key]
            if conn.msgtype != msgtype:
                raise ValueError(f"topic {key} already added with type {conn.msgtype}")
            return conn
        if msgtype not in self._typestore.fielddefs:
            raise ValueError(f"unknown message type {msgtype!r} (not in the Jazzy typestore)")
        conn = self._writer.add_connection(key, msgtype, typestore=self._typestore,
                                           offered_qos_profiles=[self._qos])
        self._conns[key] = conn
        self._counts[key] = 0
        return conn

    def write_raw(self, name: str, t_ns: int, cdr_bytes: bytes | memoryview) -> None:
        """Write one serialised (CDR, with encapsulation header) message received at ``t_ns``."""
        key = self._name(name)
        conn = self._conns.get(key)
        if conn is None:
            raise KeyError(f"topic {key} not added (call add_topic first)")
        self._writer.write(conn, int(t_ns), cdr_bytes)
        self._counts[key] += 1

    def write_joint_state(self, name: str, t_ns: int, names: Sequence[str], position: Sequence[float],
                          velocity: Sequence[float] | None = None, effort: Sequence[float] | None = None,
                          stamp_ns: int | None = None, frame_id: str = "") -> None:
        """Serialise and write a JointState (rad, rad/s, N·m). Missing/empty arrays become NaN-filled
        so every array has one entry per joint; ``stamp_ns`` defaults to ``t_ns``."""
        ts = self._typestore
        if self._js_cls is None:
            self._js_cls = (ts.types["sensor_msgs/msg/JointState"], ts.types["std_msgs/msg/Header"],
                            ts.types["builtin_interfaces/msg/Time"])
        js, header, time_cls = self._js_cls
        key = self._name(name)
        if key not in self._conns:
            self.add_topic(key, JOINT_STATE)
        n = len(names)

        def arr(v):
            if v is None or len(v) == 0:
                return np.full(n, np.nan)
            a = np.asarray(v, dtype=np.float64)
            if a.shape != (n,):
                raise ValueError(f"{key}: array of shape {a.shape} for {n} joints")
            return a

        s = int(t_ns if stamp_ns is None else stamp_ns)
        msg = js(header(time_cls(s // 1_000_000_000, s % 1_000_000_000), frame_id), list(names),
                 arr(position), arr(velocity), arr(effort))
        self.write_raw(key, t_ns, ts.serialize_cdr(msg, JOINT_STATE))


def export_bag_csv(bag_path: str | Path, csv_path: str | Path, remap: Mapping[str, str] | None = None,
                   rate_hz: float | None = None) -> Recording:
    """Read ``joint_states`` + ``motor_driver/applied`` from a bag and write them as a CSV recording."""
    rec = recording_from_bag(bag_path, remap=remap, rate_hz=rate_hz)
    write_csv(rec, csv_path)
    return rec
