"""The ros2-adapter's decisions, apart from Zenoh: ROS 2 odometry in, zentrack odometry out, velocity commands back.

For each ROS 2 robot of the fleet, once per control period dt (``tick``):

* the robot's newest ``nav_msgs/msg/Odometry``, placed in the fleet's frame by
  its ``odom_origin``, goes to the controller as a zentrack ``Odometry`` with
  the next ``seq`` and the ROS message's own stamp (whatever the robot's
  odometry rate: a 20 Hz robot's message is sent again, with a new seq). Its
  pose is the robot's; its velocities are, while tracking, the velocity the
  robot is commanded (``velocity_feedback = "commanded"``, the default): the
  law's velocity state is the one its accelerations integrate to (eq. 9), and
  a base's lag in that loop makes the bang-bang law chatter (docs/ros2.md
  gives the measured difference). ``"measured"`` sends the twist instead;
* the controller's ``AccelerationCommand`` answering it is integrated into a
  velocity command (``velocity.integrate``, eq. 9) and sent at once; a
  period without an answer repeats the held velocity, so the robot hears a
  command every period.

A robot is ``waiting`` until its first command (nothing is sent to its base:
something else may be driving it), then ``tracking``. It goes ``braking``,
ramping its commanded velocity to zero within its box (``velocity.ramp_to_zero``),
when its odometry is older than ``odometry_timeout`` (received longer ago, or
stamped longer ago by the wall clock), when no command has come for
``command_timeout`` (the controller is lost, the fleet stopped), or when the
adapter stops; at zero it is ``stopped`` and is sent zero every period. When
commands come back it tracks again, the integration seeded from its measured
velocity (``velocity.seed`` says why).

Only one velocity step per robot per period: a command that arrives after its
robot's step in a period waits for the next one (it is kept only if it is
still the newest), so no two commands add up to more than one step of the box.

No clock is read here and nothing imports Zenoh: the node passes ``now``
(monotonic) and ``wall`` (Unix time), tests pass their own.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...schemas.fleet import FleetConfig
from ...schemas.health import Ros2Robot
from ...schemas.messages import AccelerationCommand, Odometry, RobotStatus
from ..core.angles import wrap_angle
from ..runtime.counters import Counters
from .cdr import OdometrySample
from .velocity import integrate, ramp_to_zero, seed

LOG = logging.getLogger("zentrack.ros2_adapter")

WAITING, TRACKING, BRAKING, STOPPED = "waiting", "tracking", "braking", "stopped"
STATUS_EVERY_S = 1.0
"""A robot's status is published on every change and at least this often, as a robot-sim does."""


def endpoint_port(endpoint: str) -> str | None:
    """The port of a Zenoh endpoint (``tcp/192.168.1.20:7447``, ``tcp/[::1]:7447#iface=eth0``), if it names one."""
    address = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
    _, colon, port = address.rpartition(":")
    return port if colon and port.isdigit() else None


def router_unreachable(connect: Sequence[str], reason: str) -> str:
    """Why the adapter stops when no session to the robots' router opens, naming the endpoints and ports it tried
    (the user's --ros2-connect or the fleet file's, not rmw_zenohd's default port)."""
    ports = sorted({p for p in map(endpoint_port, connect) if p is not None}, key=int)
    where = f"port {ports[0]}" if len(ports) == 1 else f"ports {', '.join(ports)}" if ports else "its port"
    return (
        f"cannot reach the robots' router at {', '.join(connect)} ([ros2] connect, --ros2-connect): "
        f"is rmw_zenohd running there, and {where} open? ({reason})"
    )


@dataclass(frozen=True)
class CmdVel:
    """A velocity command for robot ``row``: forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s)."""

    row: int
    v: float
    omega: float


@dataclass(frozen=True)
class Tick:
    """What one period sends: odometry to the controller, velocity commands to the bases, changed statuses."""

    odometry: list[Odometry]
    cmd_vel: list[CmdVel]
    statuses: list[tuple[int, RobotStatus]]


class Ros2AdapterLogic:
    """The fleet's ROS 2 robots (or those of ``robots``), without a session."""

    def __init__(
        self,
        fleet: FleetConfig,
        *,
        robots: Sequence[str] | None = None,
        counters: Counters | None = None,
        log: logging.Logger = LOG,
    ) -> None:
        chosen = None if robots is None else set(robots)
        self.specs = [r for r in fleet.ros2_robots if chosen is None or r.id in chosen]
        self.ids = [r.id for r in self.specs]
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self.counters = Counters() if counters is None else counters
        self.log = log
        self.dt = fleet.controller.dt
        self.odometry_timeout = fleet.services.odometry_timeout
        self.command_timeout = fleet.services.command_timeout
        n = len(self.ids)
        params = fleet.robot_controllers(self.ids)  # each robot's own bounds ([robots.controller])
        self.a_max = np.array([params[rid].a_max for rid in self.ids], dtype=np.float64)
        self.beta_max = np.array([params[rid].beta_max for rid in self.ids], dtype=np.float64)
        origins = np.array([r.ros2.odom_origin for r in self.specs if r.ros2], dtype=np.float64).reshape(n, 3)
        self._origin_x, self._origin_y, self._origin_theta = origins[:, 0], origins[:, 1], origins[:, 2]
        self._cos_origin, self._sin_origin = np.cos(self._origin_theta), np.sin(self._origin_theta)
        # The newest odometry of each robot, in the fleet's frame.
        self.has_odometry = np.zeros(n, dtype=bool)
        self.o_stamp, self.o_x, self.o_y, self.o_theta, self.o_v, self.o_omega = (np.zeros(n) for _ in range(6))
        self.o_received = np.full(n, -np.inf)
        self.odometry_count = np.zeros(n, dtype=np.int64)
        # The zentrack odometry sent, and the commands answering it.
        self.sent_seq = np.full(n, -1, dtype=np.int64)
        self.applied_seq = np.full(n, -1, dtype=np.int64)
        self.pending = np.zeros(n, dtype=bool)
        self.p_seq = np.zeros(n, dtype=np.int64)
        self.p_a, self.p_beta = np.zeros(n), np.zeros(n)
        self.last_command_at = np.full(n, -np.inf)
        # The velocity commands.
        self.v_cmd, self.omega_cmd = np.zeros(n), np.zeros(n)
        self.published = np.zeros(n, dtype=bool)
        self.stepped = np.zeros(n, dtype=bool)  # a velocity step was sent in this period
        self.steps = np.zeros(n, dtype=np.int64)
        self.held = np.zeros(n, dtype=np.int64)  # periods that repeated the held velocity (no answer in time)
        self.state = [WAITING] * n
        self.reason = ["no odometry yet"] * n
        self._status_at = np.full(n, -np.inf)
        self._status_due: set[int] = set(range(n))
        self.cmd_vel_type: list[str | None] = [
            None if r.ros2 is None or r.ros2.cmd_vel_type == "auto" else r.ros2.cmd_vel_type for r in self.specs
        ]
        self.stopping = False
        self.commanded_feedback = np.array(
            [r.ros2 is not None and r.ros2.velocity_feedback == "commanded" for r in self.specs], dtype=bool
        )

    # -- what it knows ---------------------------------------------------------

    def robot_states(self) -> dict[str, Ros2Robot]:
        return {
            rid: Ros2Robot(
                state=self.state[i],
                reason=self.reason[i],
                cmd_vel_type=self.cmd_vel_type[i] or "unmatched",
                odometry=int(self.odometry_count[i]),
                commands=int(self.steps[i]),
                held=int(self.held[i]),
                v_cmd=float(self.v_cmd[i]),
                omega_cmd=float(self.omega_cmd[i]),
            )
            for i, rid in enumerate(self.ids)
        }

    def set_cmd_vel_type(self, row: int, type_name: str) -> None:
        """The type robot ``row``'s base listens with (``cmd_vel_type = "auto"``, read from its subscription)."""
        if self.cmd_vel_type[row] != type_name:
            self.log.info("robot %s: cmd_vel matched as %s", self.ids[row], type_name)
            self.cmd_vel_type[row] = type_name

    def stopped(self) -> bool:
        """True once no robot is moving by our command (every robot commanded is at zero)."""
        return all(s != BRAKING and s != TRACKING for s in self.state)

    # -- input ---------------------------------------------------------------

    def receive_odometry(self, row: int, sample: OdometrySample, *, now: float) -> None:
        """Keep robot ``row``'s newest odometry (by stamp), placed in the fleet's frame by its ``odom_origin``."""
        if self.has_odometry[row] and sample.stamp < self.o_stamp[row]:
            detail = f"{self.ids[row]}: odometry older than the newest, stamp {sample.stamp}"
            self.counters.reject("out_of_order", detail)
            return
        c, s = self._cos_origin[row], self._sin_origin[row]
        self.o_x[row] = self._origin_x[row] + c * sample.x - s * sample.y
        self.o_y[row] = self._origin_y[row] + s * sample.x + c * sample.y
        self.o_theta[row] = float(wrap_angle(sample.theta + self._origin_theta[row]))
        # The twist is in the robot's own (child) frame (REP-105): v and ω need no rotation.
        self.o_v[row], self.o_omega[row] = sample.v, sample.omega
        self.o_stamp[row] = sample.stamp
        self.o_received[row] = now
        if not self.has_odometry[row] and self.state[row] == WAITING:
            self.reason[row] = "odometry in, no command yet"
            self._status_due.add(row)
        self.has_odometry[row] = True
        self.odometry_count[row] += 1

    def receive_commands(self, commands: Sequence[AccelerationCommand], *, now: float) -> list[CmdVel]:
        """Take the controller's answers; the velocity commands to send at once (robots not yet stepped)."""
        rows = []
        for command in commands:
            row = self.row.get(command.robot_id)
            if row is None:
                continue  # the inbox only lets this adapter's robots through
            if command.seq > self.sent_seq[row] or command.seq < 0:
                self.counters.reject("unknown_seq", f"{command.robot_id}: command for seq {command.seq}, never sent")
                continue
            if command.seq <= self.applied_seq[row] or (self.pending[row] and command.seq <= self.p_seq[row]):
                continue  # a repeat, or overtaken by a newer answer
            if not (math.isfinite(command.linear_accel) and math.isfinite(command.angular_accel)):
                self.counters.reject("non_finite", f"{command.robot_id}: command seq {command.seq}")
                continue
            self.pending[row] = True
            self.p_seq[row] = command.seq
            self.p_a[row], self.p_beta[row] = command.linear_accel, command.angular_accel
            self.last_command_at[row] = now
            rows.append(row)
        if self.stopping or not rows:
            return []
        ready = np.array(sorted(set(rows)), dtype=np.intp)
        return self._apply(ready[~self.stepped[ready]], now=now)

    # -- output --------------------------------------------------------------

    def _apply(self, rows: np.ndarray, *, now: float) -> list[CmdVel]:
        """Integrate each robot's pending command into its velocity command (eq. 9), one step this period."""
        rows = rows[self.pending[rows]]
        if len(rows) == 0:
            return []
        last_v, last_omega = self.v_cmd[rows], self.omega_cmd[rows]  # copies (fancy indexing)
        resuming = np.array([self.state[i] != TRACKING for i in rows.tolist()], dtype=bool)
        if resuming.any():
            r = rows[resuming]
            self.v_cmd[r] = seed(self.o_v[r], self.v_cmd[r], self.published[r], step=self.a_max[r] * self.dt)
            self.omega_cmd[r] = seed(
                self.o_omega[r], self.omega_cmd[r], self.published[r], step=self.beta_max[r] * self.dt
            )
            for i in r.tolist():
                self._set_state(i, TRACKING, "commands from the controller", now)
        v, omega = integrate(
            self.v_cmd[rows], self.omega_cmd[rows], self.p_a[rows], self.p_beta[rows],
            dt=self.dt, a_max=self.a_max[rows], beta_max=self.beta_max[rows],
        )  # fmt: skip
        if resuming.any():
            # The seed and the first command together still make one step of the box from what was sent last.
            keep = resuming & self.published[rows]
            v_step, omega_step = self.a_max[rows] * self.dt, self.beta_max[rows] * self.dt
            v = np.where(keep, np.clip(v, last_v - v_step, last_v + v_step), v)
            omega = np.where(keep, np.clip(omega, last_omega - omega_step, last_omega + omega_step), omega)
        self.v_cmd[rows], self.omega_cmd[rows] = v, omega
        self.applied_seq[rows] = self.p_seq[rows]
        self.pending[rows] = False
        self.steps[rows] += 1
        return self._send(rows)

    def _send(self, rows: np.ndarray) -> list[CmdVel]:
        self.stepped[rows] = True
        self.published[rows] = True
        return [
            CmdVel(row, v, w)
            for row, v, w in zip(rows.tolist(), self.v_cmd[rows].tolist(), self.omega_cmd[rows].tolist(), strict=True)
        ]

    def _set_state(self, row: int, state: str, reason: str, now: float) -> None:
        if self.state[row] == state:
            return
        level = logging.WARNING if state == BRAKING else logging.INFO
        self.log.log(level, "robot %s: %s (%s)", self.ids[row], state, reason)
        self.state[row], self.reason[row] = state, reason
        self._status_due.add(row)

    def stop(self) -> None:
        """The adapter is stopping: every robot it commands ramps to zero (``tick`` goes on until ``stopped``)."""
        self.stopping = True

    def tick(self, *, now: float, wall: float) -> Tick:
        """One control period: the held velocity where no answer came, ramps, pending answers, new odometry."""
        cmd_vel: list[CmdVel] = []
        n = len(self.ids)
        tracking = np.array([s == TRACKING for s in self.state], dtype=bool)
        # The period that ends: a tracking robot that got no answer in it is sent its held velocity.
        late = np.flatnonzero(tracking & ~self.stepped)
        if len(late):
            self.held[late] += 1
            cmd_vel += self._send(late)
        self.stepped[:] = False
        fresh = self.has_odometry & (now - self.o_received <= self.odometry_timeout)
        fresh &= wall - self.o_stamp <= self.odometry_timeout
        for i in range(n):
            if self.state[i] not in (TRACKING, BRAKING):
                continue
            if self.stopping:
                why = "the adapter is stopping"
            elif not fresh[i]:
                why = f"no odometry for {self.odometry_timeout:g} s"
            elif now - self.last_command_at[i] > self.command_timeout:
                why = f"no command for {self.command_timeout:g} s"
            else:
                continue
            if self.state[i] == TRACKING:
                self.pending[i] = False
                self._set_state(i, BRAKING, why, now)
        # A new period: answers that came after their robot's step in the last one go now, and a
        # braking or stopped robot whose odometry is fresh and whose controller answers again resumes.
        held = np.array([s in (TRACKING, BRAKING, STOPPED) for s in self.state], dtype=bool)
        waiting_answer = np.flatnonzero(self.pending & held & fresh & ~self.stopping)
        if len(waiting_answer):
            cmd_vel += self._apply(waiting_answer, now=now)
        braking = np.array([s == BRAKING for s in self.state], dtype=bool)
        rows = np.flatnonzero(braking)
        if len(rows):
            self.v_cmd[rows], self.omega_cmd[rows] = ramp_to_zero(
                self.v_cmd[rows], self.omega_cmd[rows], dt=self.dt, a_max=self.a_max[rows], beta_max=self.beta_max[rows]
            )
            for i in rows[(self.v_cmd[rows] == 0.0) & (self.omega_cmd[rows] == 0.0)].tolist():
                self._set_state(i, STOPPED, self.reason[i], now)
            cmd_vel += self._send(rows)
        stopped = np.flatnonzero(np.array([s == STOPPED for s in self.state], dtype=bool) & ~self.stepped)
        if len(stopped):
            cmd_vel += self._send(stopped)  # zero, every period: never silent once commanded
        odometry = [] if self.stopping else self._odometry(np.flatnonzero(fresh))
        return Tick(odometry, cmd_vel, self.statuses(now, wall))

    def _odometry(self, rows: np.ndarray) -> list[Odometry]:
        """The zentrack odometry of robots ``rows``: the newest ROS odometry, each with its next seq."""
        self.sent_seq[rows] += 1
        # The law's velocity state (v_c, ω_c of eq. 9): the commanded velocity while tracking, unless the
        # robot's table asks for the measured one (docs/ros2.md, "Which velocity the controller sees").
        tracking = np.array([self.state[i] == TRACKING for i in rows.tolist()], dtype=bool)
        tracking &= self.commanded_feedback[rows]
        v = np.where(tracking, self.v_cmd[rows], self.o_v[rows])
        w = np.where(tracking, self.omega_cmd[rows], self.o_omega[rows])
        return [
            Odometry(robot_id=self.ids[i], seq=seq, stamp=stamp, x=x, y=y, theta=theta, v=v, omega=w)
            for i, seq, stamp, x, y, theta, v, w in zip(
                rows.tolist(), self.sent_seq[rows].tolist(), self.o_stamp[rows].tolist(), self.o_x[rows].tolist(),
                self.o_y[rows].tolist(), self.o_theta[rows].tolist(), v.tolist(),
                w.tolist(), strict=True,
            )
        ]  # fmt: skip

    def statuses(self, now: float, wall: float) -> list[tuple[int, RobotStatus]]:
        """The statuses due: every robot whose state changed, and every robot not told for a second."""
        due = self._status_due | set(np.flatnonzero(now - self._status_at >= STATUS_EVERY_S).tolist())
        self._status_due = set()
        out = []
        for i in sorted(due):
            self._status_at[i] = now
            seq = int(max(self.sent_seq[i], 0))
            out.append((i, RobotStatus(robot_id=self.ids[i], seq=seq, stamp=wall, state=self.state[i],
                                       reason=self.reason[i])))  # fmt: skip
        return out

    def final_commands(self) -> list[CmdVel]:
        """Zero for every robot ever commanded: what the adapter leaves its robots with as it exits."""
        rows = np.flatnonzero(self.published)
        self.v_cmd[rows] = 0.0
        self.omega_cmd[rows] = 0.0
        for i in rows.tolist():
            self._set_state(i, STOPPED, "the adapter stopped", 0.0)
        return self._send(rows)
