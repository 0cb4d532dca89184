"""Shortest forward paths between two poses with a bounded curvature: Dubins' six words.

Dubins (1957) showed that the shortest path of a forward-only vehicle with
turning radius at least R, between two poses, is one of six words of at most
three pieces: an arc (L: left, R: right, radius R) or a straight line (S),
as LSL, RSR, LSR, RSL, RLR or LRL. Each word's piece lengths have a closed
form in the start and goal poses scaled by R (Shkel & Lumelsky, 2001,
"Classification of the Dubins set"). Here every candidate is also driven
forward piece by piece and kept only if it ends at the goal, so a word whose
formula has no solution for these poses (a negative square, an arccos
beyond ±1) drops out, and the shortest of the rest is returned.

A piece is ``(length m, curvature 1/m)``: curvature +1/R turns left, −1/R
right, 0 is a line. The mission planner (``core.mission_plan``) turns pieces
into the arcs of a reference with bounded accelerations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

CLOSURE_M = 1e-6
"""How closely a candidate word, driven forward, must end at the goal (in units of R, and radians)."""


class Pose(NamedTuple):
    """A posture (x m, y m, θ rad) in the fleet's frame."""

    x: float
    y: float
    theta: float


Piece = tuple[float, float]
"""(length m, curvature 1/m) of one piece of a path; curvature 0 is a straight line."""


def _mod(angle: float) -> float:
    return angle % math.tau


def drive(start: Pose, pieces: Sequence[Piece]) -> Pose:
    """The pose at the end of ``pieces`` driven forward from ``start`` (exact arcs and lines)."""
    x, y, theta = start
    for length, curvature in pieces:
        turn = length * curvature
        if curvature == 0.0:
            x, y = x + length * math.cos(theta), y + length * math.sin(theta)
        else:
            x += (math.sin(theta + turn) - math.sin(theta)) / curvature
            y -= (math.cos(theta + turn) - math.cos(theta)) / curvature
        theta += turn
    return Pose(x, y, theta)


def _words(d: float, alpha: float, beta: float) -> list[tuple[str, tuple[float, float, float]]]:
    """Every word's (t, p, q) for the normalised problem: start (0, 0, α), goal (d, 0, β), radius 1. An arc's
    entry is its turn (rad), a line's its length (in R); a word with no solution is left out."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: list[tuple[str, tuple[float, float, float]]] = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= 0:
        angle = math.atan2(cb - ca, d + sa - sb)
        out.append(("LSL", (_mod(-alpha + angle), math.sqrt(p2), _mod(beta - angle))))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= 0:
        angle = math.atan2(ca - cb, d - sa + sb)
        out.append(("RSR", (_mod(alpha - angle), math.sqrt(p2), _mod(-beta + angle))))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        angle = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append(("LSR", (_mod(-alpha + angle), p, _mod(-beta + angle))))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        angle = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append(("RSL", (_mod(alpha - angle), p, _mod(beta - angle))))
    c = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(c) <= 1:
        p = _mod(math.tau - math.acos(c))
        t = _mod(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        out.append(("RLR", (t, p, _mod(alpha - beta - t + p))))
    c = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(c) <= 1:
        p = _mod(math.tau - math.acos(c))
        t = _mod(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2)
        out.append(("LRL", (t, p, _mod(beta - alpha - t + p))))
    return out


def _pieces(word: str, tpq: tuple[float, float, float], radius: float) -> list[Piece]:
    out = []
    for letter, value in zip(word, tpq, strict=True):
        if letter == "S":
            out.append((value * radius, 0.0))
        else:
            out.append((value * radius, (1.0 if letter == "L" else -1.0) / radius))
    return [piece for piece in out if piece[0] > 0.0]


def _arrives(end: Pose, goal: Pose, radius: float) -> bool:
    gap = math.hypot(end.x - goal.x, end.y - goal.y) / radius
    return gap <= CLOSURE_M and abs(math.remainder(end.theta - goal.theta, math.tau)) <= CLOSURE_M


def shortest_path(start: Pose, goal: Pose, radius: float, word: str | None = None) -> tuple[str, list[Piece]]:
    """The shortest forward path from ``start`` to ``goal`` with turns of radius ``radius`` (Dubins): its word
    and pieces (none when the poses are one). With ``word``, that word's path when it has one (a planner
    moving its goal by small amounts keeps the word of its first plan: near a tie, e.g. a goal right behind,
    the shortest word flips between mirror images). Raises ``ValueError`` for a radius that is not positive
    and finite."""
    if not (radius > 0.0 and math.isfinite(radius)):
        raise ValueError(f"a Dubins path needs a positive, finite radius, got {radius!r}")
    dx, dy = goal.x - start.x, goal.y - start.y
    d = math.hypot(dx, dy) / radius
    if _arrives(start, goal, radius):  # the formulas' atan2(0, 0) would make it a full turn
        return "LSL", []
    phi = math.atan2(dy, dx) if d > 0.0 else 0.0
    alpha, beta = _mod(start.theta - phi), _mod(goal.theta - phi)
    best: tuple[str, list[Piece]] | None = None
    best_length = math.inf
    for candidate, tpq in _words(d, alpha, beta):
        pieces = _pieces(candidate, tpq, radius)
        length = sum(length for length, _ in pieces)
        if candidate == word:
            length = -1.0  # the word asked for, when it arrives, whatever its length
        if length < best_length and _arrives(drive(start, pieces), goal, radius):
            best, best_length = (candidate, pieces), length
    if best is None:  # the six words cover every pair of poses; reaching here is a defect, not an input
        raise AssertionError(f"no Dubins word joins {start} to {goal} with radius {radius}")
    return best
