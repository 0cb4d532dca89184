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
"""Channels a step can draw from (``robot_effects`` uses 5); the counter is step × 8 + channel."""
_MASK = (1 << 64) - 1
_UNIT = 2.0**-53
_HALF_UNIT = 2.0**-32


def _mix(z: Keys) -> Keys:
    """SplitMix64's output function of ``z + golden``, elementwise, in place (uint64 arithmetic wraps, as it
    must); returns ``z``. In place, because a step draws a few of these per robot: allocations were most
    of their cost (bench/bench_robot_models.py)."""
    scratch = np.empty_like(z)
    z += _GOLDEN
    z ^= np.right_shift(z, np.uint64(30), out=scratch)
    z *= _MIX_1
    z ^= np.right_shift(z, np.uint64(27), out=scratch)
    z *= _MIX_2
    z ^= np.right_shift(z, np.uint64(31), out=scratch)
    return z


def robot_keys(seeds: Sequence[int], ids: Sequence[str]) -> Keys:
    """One key per robot, from its model's seed and its id."""
    crc = np.array([zlib.crc32(robot_id.encode()) for robot_id in ids], dtype=np.uint64)
    return _mix(_mix(np.array(seeds, dtype=np.uint64)) ^ crc)


def _mix_int(z: int) -> int:
    """``_mix`` of one number, in Python integers: the counter's hash, cheaper than numpy's on one element."""
    z = (z + 0x9E3779B97F4A7C15) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def _hash(keys: Keys, step: int, channel: int) -> Keys:
    """64 random bits per robot for step ``step`` and channel ``channel``."""
    return _mix(keys ^ np.uint64(_mix_int(step * _CHANNELS + channel)))


def uniform(keys: Keys, step: int, channel: int) -> FloatArray:
    """One draw per robot in [0, 1), 53 random bits, for step ``step`` and channel ``channel``."""
    bits = _hash(keys, step, channel)
    bits >>= np.uint64(11)
    draw = bits.astype(np.float64)
    draw *= _UNIT
    return draw


def normal_pair(keys: Keys, step: int, channel: int) -> tuple[FloatArray, FloatArray]:
    """Two independent standard normal draws per robot (Box-Muller) from one hash of channel ``channel``.

    Each of the two uniforms has 32 of the hash's bits: u1 in (0, 1], so the log is finite and the
    draws' tails stop at sqrt(−2 ln 2^−32) = 6.7 standard deviations, farther than any noise model here needs.
    """
    bits = _hash(keys, step, channel)
    high = (bits >> np.uint64(32)).astype(np.float64)
    high += 1.0
    high *= _HALF_UNIT  # (0, 1]
    bits &= np.uint64(0xFFFFFFFF)
    turn = bits.astype(np.float64)
    turn *= TWO_PI * _HALF_UNIT
    radius = np.sqrt(np.multiply(-2.0, np.log(high, out=high), out=high), out=high)
    return radius * np.cos(turn), np.multiply(radius, np.sin(turn, out=turn), out=turn)
