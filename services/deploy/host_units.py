"""What starts a host's services: one systemd unit per service, and start.sh for hosts without systemd.

Both run the same commands in the same order (``HostProcess``: the router
first, every service ordered after it). A unit restarts its service on
failure, so a robot-sim started before any planner is up (it waits for the
epoch ``startup_timeout``, then exits 1) simply tries again; start.sh starts
each command once and, on SIGINT or SIGTERM, stops every process it started,
by pid, newest first.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass

from ...schemas.deploy import DeployPlan, Host

STOP_GRACE_S = 15
"""SIGINT, then this long before SIGKILL (the recorder finishes its file in that time)."""


@dataclass(frozen=True)
class HostProcess:
    """One process of a host: its unit's name and its command line (``argv[0]`` the zentrack executable)."""

    name: str  # "router", "planner", "controller-1", ...
    service: str  # the plan's service name
    argv: tuple[str, ...]
    writes: str | None = None  # a file it writes, relative to the host folder

    @property
    def unit(self) -> str:
        return f"zentrack-{self.name}.service"


HARDENING = """\
NoNewPrivileges=yes
ProtectSystem=strict
ProtectHome=yes
PrivateTmp=yes
PrivateDevices=yes
ProtectKernelTunables=yes
ProtectKernelModules=yes
ProtectKernelLogs=yes
ProtectControlGroups=yes
ProtectClock=yes
ProtectHostname=yes
RestrictSUIDSGID=yes
RestrictRealtime=yes
RestrictNamespaces=yes
LockPersonality=yes
RestrictAddressFamilies=AF_INET AF_INET6 AF_UNIX AF_NETLINK
CapabilityBoundingSet=
UMask=0077
"""


def _exec_line(argv: tuple[str, ...]) -> str:
    """``argv`` for ExecStart: shell-like quoting (systemd's), with ``%`` escaped from specifier expansion."""
    return " ".join(shlex.quote(arg) for arg in argv).replace("%", "%%")


def unit_file(plan: DeployPlan, host: Host, process: HostProcess) -> str:
    """The systemd unit of ``process`` on ``host``."""
    o = plan.options
    after = "network-online.target" if process.service == "router" else "network-online.target zentrack-router.service"
    wants = "network-online.target" if process.service == "router" else "network-online.target zentrack-router.service"
    # ProtectSystem=strict leaves the whole file system read-only: only a writer gets its folder back.
    writable = f"ReadWritePaths={o.directory}\n" if process.writes else ""
    return (
        f"# zentrack {process.name} of host {host.name} (rendered by `zentrack deploy render`).\n"
        f"[Unit]\n"
        f"Description=zentrack {process.name} ({host.name})\n"
        f"After={after}\n"
        f"Wants={wants}\n"
        f"\n"
        f"[Service]\n"
        f"Type=simple\n"
        f"User={o.user}\n"
        f"Group={o.user}\n"
        f"WorkingDirectory={o.directory}\n"
        f"ExecStart={_exec_line(process.argv)}\n"
        f"Restart=on-failure\n"
        f"RestartSec=2\n"
        f"KillSignal=SIGINT\n"
        f"TimeoutStopSec={STOP_GRACE_S}\n"
        f"{HARDENING}"
        f"{writable}"
        f"\n"
        f"[Install]\n"
        f"WantedBy=multi-user.target\n"
    )


START_SH_HEAD = """\
#!/usr/bin/env bash
# Host {host}: its zentrack services, in the order of its systemd units, for a host without systemd.
# Run from anywhere: it works in its own folder. SIGINT or SIGTERM stops every process it started, by
# pid, newest first: SIGINT, then SIGKILL after {grace} s. Each process logs to logs/<name>.log.
# ZENTRACK overrides the executable ({command}).
set -u
set -m  # each service in a process group of its own, with SIGINT not ignored as it is for background jobs
cd "$(dirname "$0")"
mkdir -p logs
zentrack=${{ZENTRACK:-{command}}}
names=()
pids=()

start() {{
    local name=$1
    shift
    "$@" >"logs/$name.log" 2>&1 &
    names+=("$name")
    pids+=("$!")
    echo "started $name (pid $!)"
}}

stop() {{
    trap - INT TERM
    local i status=0 deadline=$((SECONDS + {grace}))
    for ((i = ${{#pids[@]}} - 1; i >= 0; i--)); do
        kill -INT "${{pids[i]}}" 2>/dev/null
    done
    for ((i = ${{#pids[@]}} - 1; i >= 0; i--)); do
        while kill -0 "${{pids[i]}}" 2>/dev/null && ((SECONDS < deadline)); do sleep 0.1; done
        kill -KILL "${{pids[i]}}" 2>/dev/null && echo "killed ${{names[i]}} (pid ${{pids[i]}})"
        wait "${{pids[i]}}"
        local code=$?
        echo "stopped ${{names[i]}} (pid ${{pids[i]}}): exit $code"
        ((code == 0)) || status=1
    done
    exit $status
}}

wait_router() {{  # the services are clients that exit at once without their router
    local i
    for ((i = 0; i < 300; i++)); do
        (exec 3<>/dev/tcp/127.0.0.1/$1) 2>/dev/null && return 0
        sleep 0.1
    done
    echo "the router is not listening on 127.0.0.1:$1 after 30 s (logs/router.log)" >&2
    stop
}}

trap stop INT TERM
"""


def start_script(plan: DeployPlan, host: Host, processes: list[HostProcess]) -> str:
    """start.sh of ``host``: ``processes`` in order, then wait until a signal (or until all have exited)."""
    command = plan.options.command
    lines = [START_SH_HEAD.format(host=host.name, grace=STOP_GRACE_S, command=command)]
    for process in processes:
        argv = ['"$zentrack"', *(shlex.quote(a) for a in process.argv[1:])]
        lines.append(f"start {process.name} {' '.join(argv)}\n")
        if process.service == "router":
            lines.append(f"wait_router {plan.options.port}\n")
    # ``wait`` returns when every process has exited, or at once on a signal (the trap then stops them all).
    lines.append("wait\nstop\n")
    return "".join(lines)
