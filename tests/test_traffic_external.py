"""Measured discs over Zenoh (docs/traffic.md, T4, T5): a real-time fleet whose external robot stands on a
simulated robot's line, ignoring its reference (its path is 40 m away); the simulated robot keeps clear of
it, judged from its recorded trace and the external robot's published odometry."""

from __future__ import annotations

import csv
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fleet_helpers import fleet_session, free_port, read_json, robot_table, start_cli, write_fleet

from zentrack.schemas.messages import Odometry
from zentrack.schemas.topics import ODOMETRY

pytestmark = pytest.mark.system  # a launched real-time fleet

FLEET = "guarded"
DURATION = 12.0
EXT = (0.0, 0.0)  # where the external robot stands, on a's line


def stand(session: object, stop: threading.Event) -> None:
    """The external robot: at rest at EXT, its odometry on its own key at 20 Hz, whatever it is told."""
    encoder = msgspec.json.Encoder()
    key = ODOMETRY.key(FLEET, "ext")
    seq = 0
    while not stop.is_set():
        message = Odometry(robot_id="ext", seq=seq, stamp=time.time(), x=EXT[0], y=EXT[1], theta=1.0, v=0.0,
                           omega=0.0)  # fmt: skip
        session.put(key, encoder.encode(message))  # type: ignore[attr-defined]
        seq += 1
        stop.wait(0.05)


@pytest.mark.timeout(60)
def test_a_simulated_robot_keeps_clear_of_an_external_robot_that_ignores_its_reference(tmp_path: Path) -> None:
    fleet_file = write_fleet(
        tmp_path / "fleet.toml", FLEET,
        [robot_table("a", path="line", x0=-8.0, ex0=0.0, ey0=0.0, etheta0=0.0, v0=1.0),
         robot_table("ext", path="line", y0=40.0, external=True)],
    )  # fmt: skip
    port = free_port()
    out, traces = tmp_path / "out.json", tmp_path / "traces"
    launcher = start_cli(
        "fleet", "launch", str(fleet_file), "--duration", str(DURATION), "--start-delay", "3",
        "--listen", f"tcp/127.0.0.1:{port}",
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), "--trace-dir", str(traces),
        out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    stop = threading.Event()
    try:
        with fleet_session(launcher, port, FLEET) as session:
            standing = threading.Thread(target=stand, args=(session, stop), daemon=True)
            standing.start()
            launcher.wait(timeout=DURATION + 30)
            stop.set()
            standing.join(timeout=5)
    finally:
        stop.set()
        launcher.stop()
    assert out.is_file(), launcher.report()
    with (traces / "a.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    x, y = (np.array([float(r[name]) for r in rows]) for name in ("x", "y"))
    accel = np.array([float(r["a"]) for r in rows])
    gap = np.hypot(x - EXT[0], y - EXT[1])
    # a drove towards ext (its path starts 8 m away; a busy machine starts the robot-sim later, further on)
    # and stayed clear of its measured disc: held, where unheld at 1 m/s it would have passed x = 0.
    assert gap.min() >= 0.3 + 0.3 + 0.1 and gap[0] > gap.min() + 1.0, (gap[0], gap.min())
    assert np.all(x < EXT[0]), x.max()
    assert np.all(np.abs(accel) <= 0.3 * (1 + 1e-9))
    summary = read_json(out)
    assert summary["robots"]["a"].get("traffic_wait_s", 0.0) > 0.0, summary["robots"]["a"]
