"""Random numbers as a pure function of (robot, step, channel): the robot models' noise, jitter and slip.

A stream per robot would make a robot's draws depend on which other robots
share its generator: a fleet split into shards, or ``simulate`` grouping the
robots by their parameters, would then draw other numbers than one robot-sim
of them all. Hashing a counter instead (the idea of counter-based generators,
Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011) gives
each draw from its robot's key, the step and the channel alone, in any
process, any order and any subset, vectorised over the robots.

The hash is SplitMix64's finaliser (Steele, Lea and Flood, "Fast splittable
pseudorandom number generators", OOPSLA 2014); a robot's key mixes the
model's ``seed`` with the CRC-32 of its id (stable across processes, unlike
Python's ``hash``).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .angles import TWO_PI, FloatArray

Keys = NDArray[np.uint64]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_CHANNELS = 8
"""Channels a step can draw from (``robot_effects`` uses 7); the counter is step × 8 + channel."""
_UNIT = 2.0**-53


def _mix(z: Keys) -> Keys:
    """SplitMix64's output function of ``z + golden``, elementwise (uint64 arithmetic wraps, as it must)."""
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX_1
    z = (z ^ (z >> np.uint64(27))) * _MIX_2
    return z ^ (z >> np.uint64(31))


def robot_keys(seeds: Sequence[int], ids: Sequence[str]) -> Keys:
    """One key per robot, from its model's seed and its id."""
    crc = np.array([zlib.crc32(robot_id.encode()) for robot_id in ids], dtype=np.uint64)
    return _mix(_mix(np.array(seeds, dtype=np.uint64)) ^ crc)


def uniform(keys: Keys, step: int, channel: int) -> FloatArray:
    """One draw per robot in [0, 1), 53 random bits, for step ``step`` and channel ``channel``."""
    counter = _mix(np.array([step * _CHANNELS + channel], dtype=np.uint64))
    return (_mix(keys ^ counter) >> np.uint64(11)).astype(np.float64) * _UNIT


def normal_pair(keys: Keys, step: int, channel: int) -> tuple[FloatArray, FloatArray]:
    """Two independent standard normal draws per robot (Box-Muller, from channels ``channel`` and ``channel + 1``)."""
    radius = np.sqrt(-2.0 * np.log1p(-uniform(keys, step, channel)))  # 1 − u is in (0, 1]: the log is finite
    turn = TWO_PI * uniform(keys, step, channel + 1)
    return radius * np.cos(turn), radius * np.sin(turn)
