"""A leak check: no service's resident memory grows through a real-time run with the recorder on.

The short form of ``bench/bench_soak.py`` (issue 14, target 4): a real-time
fleet with the recorder, a sample of each service's RSS every 5 s; from the
sample at 20 s (allocators, caches and Zenoh's buffers settle before then)
to the last one, every service grows by less than 5 %. A service that keeps
something per message (a window that is never trimmed, a queue that is not
drained) grows with the run and fails it. The launcher is held to the same
bound: its monitor computes the metrics as the run goes and keeps no message.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from bench_soak import LAUNCHER, SERVICES, print_table, soak

ROBOTS = 100
SECONDS = 60.0
WARMUP = 20.0
MAX_GROWTH = 0.05


@pytest.mark.system
@pytest.mark.timeout(240)
def test_no_service_grows_after_the_first_20_seconds(tmp_path: Path) -> None:
    result = soak(ROBOTS, SECONDS, interval=5.0, warmup=WARMUP, folder=tmp_path)
    print_table(result)  # shown by pytest on failure: the whole curve, not only the verdict
    print(f"CPU seconds: {result.cpu_s}; messages: {result.messages}")
    assert result.exit_code == 0, result.output[-3000:]
    assert result.times[-1] >= SECONDS - 5.0 and result.times[result.warm_index()] >= WARMUP
    growth = result.growth()
    assert set(SERVICES) <= set(growth) and LAUNCHER in growth
    for service in (*SERVICES, LAUNCHER):
        assert growth[service] is not None, f"{service} was restarted"
        assert growth[service] < MAX_GROWTH, f"{service} grew {100 * growth[service]:.1f} %"
