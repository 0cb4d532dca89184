"""A real ``zentrack recorder`` process fed columnar batches over Zenoh on loopback, then read by the log tools."""

from __future__ import annotations

import json
import time
from pathlib import Path

import msgspec
import pytest
import zenoh
from fleet_helpers import free_port, robot_table, run_cli, start_cli, wait_for_alive, write_fleet, zenoh_session
from log_helpers import KINDS, SENDERS, assert_valid_mcap, columnar_batch, step_messages

from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.health import RecorderHealth, decode_health
from zentrack.services.logs.reader import McapLog

STEPS = 40


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_recorder_process_records_columnar_batches_the_log_tools_read(tmp_path: Path) -> None:
    fleet = generated_fleet(robots=3, path="line", name="colsys")
    fleet_file = write_fleet(tmp_path / "fleet.toml", "colsys", [robot_table(r.id, path="line", y0=r.y0)
                                                                for r in fleet.robots])  # fmt: skip
    out = tmp_path / "columns.mcap"
    port = free_port()
    recorder = start_cli(
        "recorder", "--out", str(out), "--fleet", str(fleet_file), "--clock", "real-time", "--derived-rate", "0",
        "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", out_dir=tmp_path, name="recorder",
    )  # fmt: skip
    start = time.time()
    try:
        with zenoh_session(f"tcp/127.0.0.1:{port}") as session:
            wait_for_alive(session, "colsys", "recorder", timeout=30, process=recorder)
            for k in range(STEPS):
                messages = step_messages(fleet, k, stamp=start + 0.02 * k)
                for kind in KINDS:
                    session.put(f"zentrack/colsys/@batch/{kind}/{SENDERS[kind]}", columnar_batch(kind, messages[kind]),
                                congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
                if k == 10:  # malformed: cut short, and from another sender than its key's
                    odometry = columnar_batch("odom", messages["odom"])
                    session.put("zentrack/colsys/@batch/odom/robot-sim", odometry[:-3])
                    session.put("zentrack/colsys/@batch/odom/robot-sim", columnar_batch("odom", messages["odom"], "x"))
                time.sleep(0.01)
            time.sleep(0.5)
            replies = list(session.get("zentrack/colsys/@health/recorder/recorder", timeout=5.0))
            assert replies and replies[0].ok is not None
            health = decode_health(replies[0].ok.payload.to_bytes())
        assert isinstance(health, RecorderHealth), health
        assert health.recording.recorded == {kind: 3 * STEPS for kind in KINDS}
        assert health.rejected == {"malformed": 1, "key_mismatch": 1}
        assert recorder.stop(grace=10) == 0, recorder.report()
    finally:
        recorder.kill()
    assert_valid_mcap(out)
    with McapLog(out) as log:
        encodings = {c.topic: c.message_encoding for c in log.raw_channels()}
    assert encodings == {f"zentrack/colsys/@batch/{kind}/{SENDERS[kind]}": "cdr" for kind in KINDS}
    info = json.loads(run_cli("log", "info", str(out), "--json", timeout=60).stdout)
    assert info["robots"] == [r.id for r in fleet.robots] and info["rejected"] == {"malformed": 1, "key_mismatch": 1}
    batch_rows = [c for c in info["channels"] if "@batch" in c["topic"]]
    assert {(c["schema"], c["message_encoding"], c["messages"], c["items"]) for c in batch_rows} == {
        (f"zentrack_msgs/msg/{name}Columns", "cdr", STEPS, 3 * STEPS) for name in ("Odometry", "Reference", "Command")
    }
    report = run_cli("log", "report", str(out), "--out", str(tmp_path / "report"), timeout=90)
    assert report.returncode == 0, report.stderr
    metrics = msgspec.json.decode((tmp_path / "report" / "metrics.json").read_bytes())
    assert {rid: m["steps"] for rid, m in metrics["robots"].items()} == {r.id: STEPS for r in fleet.robots}
