"""
A bag as ``ros2 bag record`` of ROS 2 Jazzy writes it (MCAP storage), read by ``nfodd analyse``.

rosbag2 cannot be built here, so the bag is written with the ``mcap`` library record by record
the way rosbag2 does it, following (github.com/ros2/rosbag2, branch jazzy):

- ``rosbag2_storage_mcap/src/mcap_storage.cpp``: profile "ros2"; the plugin's writer options
  (``open_impl``: no chunk CRC, compression None unless a preset or storage config says
  otherwise, the mcap default chunk size of 768 KiB, no data-section CRC, summary CRC, message
  indexes); one Schema per message type (``create_topic``: name the type, encoding "ros2msg"
  from ``LocalMessageDefinitionSource``, data the full definition text); one Channel per topic
  (message encoding "cdr", metadata ``offered_qos_profiles`` = ``serialize_rclcpp_qos_vector``
  of the publishers' offers, version 9, and ``topic_type_hash``); each Message with sequence 0,
  log time = the recorder's receive time, publish time = the publisher's source timestamp
  (``write_lock_free``); a Metadata record "rosbag2" with ``serialized_metadata`` (the
  BagMetadata YAML) at open and again at close (``update_metadata``, called by
  ``rosbag2_cpp/src/rosbag2_cpp/writers/sequential_writer.cpp`` in ``open`` and ``close``);
- ``rosbag2_cpp/.../sequential_writer.cpp``: the file ``<bag dir name>_0.mcap``,
  ``metadata.yaml`` written at close (``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``,
  the fields of ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``, ``version`` 9 from
  ``bag_metadata.hpp``), ``ros_distro`` from ROS_DISTRO, no custom data;
- ``rosbag2_transport/src/rosbag2_transport/recorder.cpp``: the receive time is
  ``node->now()``: with ``--use-sim-time`` the latest /clock the recorder got (plant_sim
  publishes it every 100 samples); it subscribes only once the first /clock came
  (``wait_until_started``); latched history (the accepted setpoints) comes when it subscribes.

The recording starts late (sample 30000, 3 s) and holds only some topics: the analysis places
the receive-timed samples (consecutive, from an estimated first sample), computes what it can
and says what it cannot and why, with no traceback.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from nfodd_bringup import analyse
from nfodd_bringup.bag import msgtypes
from nfodd_common import constants as C
from nfodd_common import topics as T
from tables import run_cells

mcap_writer = pytest.importorskip("mcap.writer")
pytest.importorskip("rosbags.typesys")

P = C.SAMPLE_PERIOD_NS
K0, N, K_STEP = 30000, 40000, 45000  # from 3 s for 4 s; a setpoint step at 4.5 s
CLOCK_PERIOD = 100  # plant_sim's clock_period_samples default
INF = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
#: the recorded topics: their types and the QoS their publishers offer (nfodd_ros.qos), as rmw
#: reports it in the graph (rosbag2 stores the offers it saw)
SAMPLE_OFFER = {"history": "keep_last", "depth": 10000, "reliability": "reliable",
                "durability": "volatile", "liveliness": "automatic",
                "lease": {"sec": 1, "nsec": 0}}
TOPICS = {
    T.LDV_FLYING_HEIGHT_NM: (T.FLOAT64_TYPE, SAMPLE_OFFER),
    T.PLANT_FLYING_HEIGHT_NM: (T.FLOAT64_TYPE, SAMPLE_OFFER),
    T.ACCEPTED_SETPOINT: (T.SETPOINT_TYPE, {
        "history": "keep_last", "depth": T.SETPOINT_HISTORY, "reliability": "reliable",
        "durability": "transient_local", "liveliness": "automatic", "lease": INF}),
    T.CLOCK: ("rosgraph_msgs/msg/Clock", {
        "history": "keep_last", "depth": 10, "reliability": "reliable",
        "durability": "volatile", "liveliness": "automatic", "lease": INF}),
}
#: per-sample topics: how many samples the recorder's /clock lags behind their messages
LAG = {T.LDV_FLYING_HEIGHT_NM: 37, T.PLANT_FLYING_HEIGHT_NM: 12}


def _qos_list(o: dict) -> list:
    """One publisher's profile as rosbag2's convert<rclcpp::QoS>::encode (version 9) gives it."""
    return [{"history": o["history"], "depth": o["depth"], "reliability": o["reliability"],
             "durability": o["durability"], "deadline": dict(INF), "lifespan": dict(INF),
             "liveliness": o["liveliness"], "liveliness_lease_duration": dict(o["lease"]),
             "avoid_ros_namespace_conventions": False}]


def _flying_height(n_total: int) -> np.ndarray:
    """A 1650 nm flight with runout, stepping to 1200 nm at K_STEP (first order, 20 ms)."""
    k = np.arange(n_total)
    tau = 0.02 / C.SAMPLE_PERIOD_S
    fh = np.where(k < K_STEP, 1650.0, 1200.0 + 450.0 * np.exp(-(k - K_STEP) / tau))
    return fh + 300.0 * np.sin(2 * np.pi * C.SPINDLE_HZ * k * C.SAMPLE_PERIOD_S)


def _receive_time(k: int, lag: int, first_clock: int) -> int:
    """The recorder's ROS time when it got sample k's message: the latest /clock."""
    c = ((k - lag) // CLOCK_PERIOD) * CLOCK_PERIOD
    return max(c, first_clock) * P


def write_rosbag2_bag(bag_dir, sim_time: bool = True) -> np.ndarray:
    """Write the bag ``ros2 bag record [--use-sim-time] TOPICS`` gives; returns the signal."""
    CompressionType = mcap_writer.CompressionType
    ts = msgtypes.typestore_with(T.SETPOINT_TYPE)
    fh = _flying_height(K0 + N)
    bag_dir.mkdir()
    name = f"{bag_dir.name}_0.mcap"
    first_clock = K0  # the /clock the recorder waited for before it subscribed
    wall0 = 1_797_000_000_000_000_000  # the publishers' source timestamps (0.1x real time)

    def wall(k: int) -> int:
        return wall0 + (k - K0) * P * 10

    def log_time(k: int, lag: int) -> int:
        return _receive_time(k, lag, first_clock) if sim_time else wall(k) + 250_000

    # what came, in receive order: (log time, publish time, topic, CDR payload)
    msgs = []
    # the latched history, at subscription: the setpoint in force since sample 0
    sp0 = ts.types["nfodd_interfaces/msg/Setpoint"](sample_index=0, setpoint_nm=1650.0,
                                                    source="initial")
    msgs.append((log_time(K0, 0), wall0 - 3 * 10**10, T.ACCEPTED_SETPOINT,
                 ts.serialize_cdr(sp0, T.SETPOINT_TYPE)))
    Float64 = ts.types["std_msgs/msg/Float64"]
    Clock = ts.types["rosgraph_msgs/msg/Clock"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    for k in range(K0, K0 + N):
        for topic, lag in LAG.items():
            v = fh[k] - (1.0 if topic == T.PLANT_FLYING_HEIGHT_NM else 0.0)
            msgs.append((log_time(k, lag), wall(k), topic,
                         ts.serialize_cdr(Float64(data=float(v)), T.FLOAT64_TYPE)))
        if (k + 1) % CLOCK_PERIOD == 0:  # plant_sim: /clock = the next sample's time
            ns = (k + 1) * P
            clock = Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9))
            msgs.append((log_time(k + 1, 0), wall(k), T.CLOCK,
                         ts.serialize_cdr(clock, "rosgraph_msgs/msg/Clock")))
        if k == K_STEP:  # the accepted setpoint of a service call, live
            sp = ts.types["nfodd_interfaces/msg/Setpoint"](sample_index=K_STEP,
                                                           setpoint_nm=1200.0,
                                                           source="service")
            msgs.append((log_time(k, 40), wall(k), T.ACCEPTED_SETPOINT,
                         ts.serialize_cdr(sp, T.SETPOINT_TYPE)))
    msgs.sort(key=lambda m: m[0])  # the file holds them in the order they came
    counts = {t: sum(1 for m in msgs if m[2] == t) for t in TOPICS}
    start = min(m[0] for m in msgs)
    end = max(m[0] for m in msgs)

    def bag_metadata(final: bool) -> dict:  # rosbag2_storage/yaml.hpp, BagMetadata (v9)
        topics = [{"topic_metadata": {
            "name": t, "type": typ, "serialization_format": "cdr",
            "offered_qos_profiles": _qos_list(offer),
            "type_description_hash": msgtypes.type_hash(typ)},
            "message_count": counts[t] if final else 0} for t, (typ, offer) in TOPICS.items()]
        total = len(msgs) if final else 0
        return {"version": 9, "storage_identifier": "mcap",
                "duration": {"nanoseconds": end - start if final else 0},
                "starting_time": {"nanoseconds_since_epoch": start if final else 0},
                "message_count": total, "topics_with_message_count": topics if final else [],
                "compression_format": "", "compression_mode": "",
                "relative_file_paths": [name],
                "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                           "duration": {"nanoseconds": end - start},
                           "message_count": total}] if final else [],
                "custom_data": {}, "ros_distro": "jazzy"}

    with open(bag_dir / name, "wb") as f:
        # noChunkCRC, compression None, mcap's default chunk size, data CRC off
        w = mcap_writer.Writer(f, chunk_size=768 * 1024, compression=CompressionType.NONE,
                               enable_crcs=False, enable_data_crcs=False)
        w.start(profile="ros2", library="libmcap 1.3.0")  # mcap_vendor: mcap C++ v1.3.0
        w.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(bag_metadata(False))})
        channels, schemas = {}, {}
        for t, (typ, offer) in TOPICS.items():
            if typ not in schemas:
                schemas[typ] = w.register_schema(
                    typ, "ros2msg", msgtypes.full_definition(typ).encode())
            channels[t] = w.register_channel(t, "cdr", schemas[typ], metadata={
                "offered_qos_profiles": yaml.safe_dump(_qos_list(offer), sort_keys=False),
                "topic_type_hash": msgtypes.type_hash(typ)})
        for lt, pt, t, data in msgs:
            w.add_message(channels[t], log_time=lt, data=bytes(data), publish_time=pt,
                          sequence=0)
        w.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(bag_metadata(True))})
        w._Writer__enable_crcs = True  # the summary CRC is written (noSummaryCRC false)
        w.finish()
    (bag_dir / "metadata.yaml").write_text(
        yaml.safe_dump({"rosbag2_bagfile_information": bag_metadata(True)}, sort_keys=False))
    return fh


def test_the_bag_is_one_rosbag2_readers_open(tmp_path):
    """The bag is what rosbag2 writes: rosbags (a rosbag2 reader) and mcap read it back."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    write_rosbag2_bag(tmp_path / "rec")
    with Reader(tmp_path / "rec") as r:
        conns = {c.topic: c for c in r.connections}
        assert set(conns) == set(TOPICS)
        assert conns[T.LDV_FLYING_HEIGHT_NM].msgcount == N
        q = conns[T.ACCEPTED_SETPOINT].ext.offered_qos_profiles[0]
        assert q.durability.name == "TRANSIENT_LOCAL"
    with open(tmp_path / "rec" / "rec_0.mcap", "rb") as f:
        s = make_reader(f).get_summary()
        assert {sc.encoding for sc in s.schemas.values()} == {"ros2msg"}
        assert all(ch.message_encoding == "cdr" for ch in s.channels.values())
        assert all(c.compression == "" for c in s.chunk_indexes)


def test_nfodd_analyse_reads_a_late_partial_ros2_bag_record_bag(tmp_path, capsys):
    fh = write_rosbag2_bag(tmp_path / "rec")
    jf = tmp_path / "m.json"
    rc = analyse.main([str(tmp_path / "rec"), "--scenario", "flying-height-1650",
                       "--json", str(jf), "--no-report"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "Traceback" not in out + err
    doc = json.loads(jf.read_text())
    m, why, notes = doc["metrics"], doc["not_computed"], doc["notes"]
    # receive times: placed as consecutive samples from an estimate within a /clock period
    placed = [n for n in notes if "receive times" in n]
    assert len(placed) == 2, notes
    for n in placed:
        k0 = int(n.split("consecutive from sample ")[1].split()[0])
        assert K0 - 2 * CLOCK_PERIOD <= k0 <= K0, n
    assert any("the recording starts late" in n for n in notes), notes
    assert "the recording starts late" in err
    # what the recorded window holds is computed: the mean flying height before control
    assert m["fh_mean_before_nm"] == pytest.approx(float(np.mean(fh[50000:51000])), abs=1.0)
    # the step is found at its accepted sample; settling as first-order theory (tau ln 20 = 60
    # ms of a 20 ms response) give or take the placement's error (two /clock periods)
    (st,) = m["setpoint_steps"]
    assert st["t_s"] == pytest.approx(K_STEP * C.SAMPLE_PERIOD_S) and st["to_nm"] == 1200.0
    assert 0.05 - 0.02 < st["settling_time_s"] < 0.07 + 0.02
    # the topics not recorded: each metric that needs one says which
    assert T.AIC_MODEL_ERROR_NM in why["model_error_db"]
    assert T.PLANT_SUPERVISOR_STATE in why["supervisor_final_state"]
    cells = run_cells(out)
    for key, reason in why.items():
        assert any(c.startswith(f"not computed: {reason}") for c in cells), key


def test_wall_clock_ros2_bag_record_bag_is_one_line(tmp_path, capsys):
    """Without --use-sim-time rosbag2 logs wall-clock receive times: no sample can be known."""
    write_rosbag2_bag(tmp_path / "rec", sim_time=False)
    rc = analyse.main([str(tmp_path / "rec"), "--scenario", "flying-height-1650",
                       "--no-report"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("error: ") and "--use-sim-time" in err
