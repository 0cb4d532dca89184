"""The deployment plan, ``zentrack deploy check`` and ``deploy render`` (schemas/deploy.py, services/deploy/render.py).

* A plan decodes strictly, its errors with file:line (the fleet file's decoder);
* ``check`` refuses the plans of issue 15 with one clear line per problem and exit 1 (exit 2: unreadable);
* ``render`` writes folders that hold their own host's certificates only (never ca.key), endpoints of the
  plan's layout, the deploy/ files' access-control policy, units with the hardening, and a start.sh that
  bash accepts;
* the units pass ``systemd-analyze verify`` (with ExecStart pointed at this venv's zentrack, which verify
  requires to exist), and the same check reports a broken unit, so a pass means something.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from deploy_helpers import DEPLOY, config_json
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.deploy import decode_plan, is_address
from zentrack.schemas.errors import ConfigError
from zentrack.services.deploy.zenoh_files import access_control

FLEET_TOML = """
name = "dep"
[[robots]]
id = "r1"
path = "line"
[[robots]]
id = "r2"
path = "circle"
"""

VENV_ZENTRACK = Path(sys.executable).with_name("zentrack")


def plan_text(security: str = "plain", *, hosts: str | None = None, options: str = "") -> str:
    hosts = hosts or (
        '[[hosts]]\nname = "host-a"\naddress = "10.0.0.1"\nservices = ["router", "planner", "controller", "recorder"]\n'
        '[[hosts]]\nname = "host-b"\naddress = "10.0.0.2"\nservices = ["router", "robot-sim"]\n'
    )
    return f'fleet = "fleet.toml"\nsecurity = "{security}"\n{hosts}[options]\ncommand = "{VENV_ZENTRACK}"\n{options}'


def write_plan(folder: Path, text: str) -> Path:
    (folder / "fleet.toml").write_text(FLEET_TOML)
    plan = folder / "plan.toml"
    plan.write_text(text)
    return plan


def invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


def test_a_plan_is_strict_and_its_errors_name_file_and_line() -> None:
    with pytest.raises(ConfigError, match=r"^plan.toml:7: Object contains unknown field `servces`"):
        decode_plan(
            'fleet = "f.toml"\n[[hosts]]\nname = "a"\naddress = "10.0.0.1"\nservices = ["router"]\n'
            '[[hosts]]\nservces = ["router"]\n',
            source="plan.toml",
        )
    with pytest.raises(ConfigError, match=r"^plan.toml:2: Invalid enum value 'tls' - at `\$.security`"):
        decode_plan('fleet = "f.toml"\nsecurity = "tls"\nhosts = []\n', source="plan.toml")
    with pytest.raises(ConfigError, match=r"^plan.toml:3: .*`\$.options.controllers`"):
        decode_plan('fleet = "f.toml"\n[options]\ncontrollers = 0\n', source="plan.toml")


@pytest.mark.parametrize(
    ("text", "ok"),
    [("10.0.0.1", True), ("fe80::1", True), ("host-a.fleet.lan", True), ("host-a", True),
     ("10.0.0", False), ("300.1.1.1", False), ("host a", False), ("-host", False), ("0.0.0.0", False),
     ("224.0.0.1", False), ("", False), ("tcp/10.0.0.1:7447", False)],
)  # fmt: skip
def test_addresses(text: str, ok: bool) -> None:
    assert is_address(text) is ok


A = '[[hosts]]\nname = "host-a"\naddress = "10.0.0.1"\nservices = '
B = '[[hosts]]\nname = "host-b"\naddress = "10.0.0.2"\nservices = '


@pytest.mark.parametrize(
    ("hosts", "message"),
    [
        (A + '["router", "planner", "controller"]\n' + B + '["router"]\n', "service 'robot-sim' is on no host"),
        (
            A + '["router", "planner", "controller"]\n' + B + '["router", "planner", "robot-sim"]\n',
            "two planners (host-a, host-b): a fleet runs one",
        ),
        (
            A + '["router", "planner", "controller"]\n' + B + '["robot-sim"]\n',
            "host 'host-b' has no router, so no router path reaches it: its services (robot-sim) are clients",
        ),
        (
            A + '["planner", "controller"]\n' + B + '["router", "robot-sim"]\n',
            "the first host 'host-a' has no router: with routers = 'star' no other host reaches it",
        ),
        (
            A.replace("10.0.0.1", "10.0.0.300") + '["router", "planner", "controller"]\n' + B + '["robot-sim"]\n',
            "host 'host-a': address '10.0.0.300' is not an IP address or a host name",
        ),
        (
            A + '["router", "planner", "controller"]\n' + B.replace("10.0.0.2", "10.0.0.1") + '["robot-sim"]\n',
            "address '10.0.0.1' is given to more than one host",
        ),
    ],
    ids=["service-on-no-host", "two-planners", "host-without-router", "hub-without-router", "bad-address",
         "same-address"],
)  # fmt: skip
def test_check_refuses_a_bad_plan(hosts: str, message: str, tmp_path: Path) -> None:
    plan = write_plan(tmp_path, plan_text(hosts=hosts))
    code, output = invoke("deploy", "check", str(plan))
    assert code == 1, output
    assert f"{plan}: {message}" in output
    assert "problem" in output.splitlines()[-1]
    code, output = invoke("deploy", "render", str(plan), "--out", str(tmp_path / "out"))
    assert code == 1 and message in output and not (tmp_path / "out").exists()


def test_check_exit_codes(tmp_path: Path) -> None:
    plan = write_plan(tmp_path, plan_text())
    code, output = invoke("deploy", "check", str(plan))
    assert code == 0 and "ok, plain, routers star" in output, output
    code, output = invoke("deploy", "check", str(tmp_path / "missing.toml"))
    assert code == 2 and "cannot read plan" in output
    plan.write_text("fleet = [")
    code, output = invoke("deploy", "check", str(plan))
    assert code == 2 and "not valid TOML" in output


def render(tmp_path: Path, security: str, **kwargs: str) -> Path:
    plan = write_plan(tmp_path, plan_text(security, **kwargs))
    code, output = invoke("deploy", "render", str(plan), "--out", str(tmp_path / "out"))
    assert code == 0, output
    return tmp_path / "out"


def json5(path: Path, key: str) -> object:
    return config_json(zenoh.Config.from_file(str(path)), key)


SECURED = pytest.mark.system  # deploy/make-certs.sh: openssl processes


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "security", ["plain", pytest.param("mtls", marks=SECURED), pytest.param("usrpwd", marks=SECURED)]
)
def test_render_writes_a_self_contained_folder_per_host(security: str, tmp_path: Path) -> None:
    out = render(tmp_path, security)
    a, b = out / "host-a", out / "host-b"
    assert sorted(p.name for p in out.iterdir()) == ["host-a", "host-b"]
    assert not list(out.rglob("ca.key")), "ca.key never leaves the CA folder"
    assert (tmp_path / "ca" / "ca.key").is_file() or security == "plain"
    certs = {
        host.name: sorted(p.name for p in (host / "certs").glob("*")) for host in (a, b) if (host / "certs").exists()
    }
    if security == "mtls":
        assert certs["host-a"] == sorted(
            [
                "ca.pem",
                *(f"{n}.{e}" for n in ("router-host-a", "planner", "controller", "recorder") for e in ("pem", "key")),
            ]
        )
        assert certs["host-b"] == sorted(
            ["ca.pem", *(f"{n}.{e}" for n in ("router-host-b", "robot-sim") for e in ("pem", "key"))]
        )
    elif security == "usrpwd":
        assert certs == {h: ["ca.pem", f"router-{h}.key", f"router-{h}.pem"] for h in ("host-a", "host-b")}
        users_a = (a / "users.txt").read_text().split()
        assert [u.split(":")[0] for u in users_a] == ["controller", "planner", "recorder", "router-host-b"]
        assert [u.split(":")[0] for u in (b / "users.txt").read_text().split()] == ["robot-sim"]
        assert (a / "users.txt").stat().st_mode & 0o077 == 0
    else:
        assert certs == {}
    scheme = {"plain": "tcp", "mtls": "tls", "usrpwd": "tcp"}[security]
    router_port = 7448 if security == "usrpwd" else 7447
    # host-a is the hub of the star: it listens off loopback; host-b connects to its address.
    listen_a = json5(a / "zenoh" / "router.json5", "listen/endpoints")
    assert f"{'tls' if security != 'plain' else 'tcp'}/0.0.0.0:{router_port}" in listen_a  # type: ignore[operator]
    assert json5(b / "zenoh" / "router.json5", "listen/endpoints") == [f"{scheme}/127.0.0.1:7447"]
    connect_b = json5(b / "zenoh" / "router.json5", "connect/endpoints")
    assert connect_b == [f"{'tcp' if security == 'plain' else 'tls'}/10.0.0.1:{router_port}"]
    for service in ("planner", "controller", "recorder"):
        client = a / "zenoh" / f"{service}.json5"
        assert json5(client, "mode") == "client"
        assert json5(client, "connect/endpoints") == [f"{scheme}/127.0.0.1:7447"]
        assert json5(client, "scouting/multicast/enabled") is False
    if security != "plain":
        policy = json5(a / "zenoh" / "router.json5", "access_control")
        assert policy == json5(b / "zenoh" / "router.json5", "access_control")
        deploy_policy = json5(DEPLOY / security / "router-a.json5", "access_control")
        assert isinstance(policy, dict) and isinstance(deploy_policy, dict)
        assert policy["rules"] == deploy_policy["rules"] and policy["policies"] == deploy_policy["policies"]
    assert (a / "fleet.toml").read_text() == FLEET_TOML
    assert sorted(p.name for p in (a / "systemd").iterdir()) == [
        f"zentrack-{name}.service" for name in ("controller", "planner", "recorder", "router")
    ]
    for host in (a, b):
        assert (host / "start.sh").stat().st_mode & 0o111
        if security == "plain":
            continue  # the fast tier starts no process; the other variants (they run openssl) check the syntax
        checked = subprocess.run(["bash", "-n", str(host / "start.sh")], capture_output=True, text=True, timeout=10)
        assert checked.returncode == 0, checked.stderr


@pytest.mark.parametrize("security", ["mtls", "usrpwd"])
def test_the_rendered_policy_is_the_deploy_files(security: str) -> None:
    """deploy/<security>/router-*.json5 and the rendered routers enforce one policy (routers router-a, -b)."""
    generated = access_control(security, ["router-a", "router-b"])  # type: ignore[arg-type]
    for router in ("a", "b"):
        policy = json5(DEPLOY / security / f"router-{router}.json5", "access_control")
        assert isinstance(policy, dict)
        fields = ("id", "key_exprs", "messages", "flows", "permission")
        assert [{k: r[k] for k in fields} for r in policy["rules"]] == generated["rules"]
        assert policy["policies"] == generated["policies"]
        assert [{k: v for k, v in s.items() if v} for s in policy["subjects"]] == generated["subjects"]


def test_a_mesh_links_every_router_to_the_routers_before_it(tmp_path: Path) -> None:
    hosts = (
        A + '["router", "planner", "controller"]\n' + B + '["router", "robot-sim"]\n'
        + '[[hosts]]\nname = "host-c"\naddress = "host-c.fleet.lan"\nservices = ["router", "recorder"]\n'
    )  # fmt: skip
    plan = plan_text(hosts=hosts).replace('security = "plain"', 'security = "plain"\nrouters = "mesh"')
    out = tmp_path / "out"
    write_plan(tmp_path, plan)
    code, output = invoke("deploy", "render", str(tmp_path / "plan.toml"), "--out", str(out))
    assert code == 0, output
    router = {h: out / h / "zenoh" / "router.json5" for h in ("host-a", "host-b", "host-c")}
    assert json5(router["host-a"], "connect/endpoints") == []
    assert json5(router["host-b"], "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    assert json5(router["host-c"], "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert json5(router["host-a"], "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert json5(router["host-b"], "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert json5(router["host-c"], "listen/endpoints") == ["tcp/127.0.0.1:7447"]  # nobody connects to the last


def units(folder: Path) -> list[Path]:
    return sorted(folder.glob("*/systemd/*.service"))


def test_units_order_after_the_router_and_are_hardened(tmp_path: Path) -> None:
    out = render(tmp_path, "plain", options='controllers = 2\nrecord = "runs/fleet.mcap"\n')
    for unit in units(out):
        parser = configparser.ConfigParser(strict=True, interpolation=None)
        parser.optionxform = str  # type: ignore[assignment,method-assign]
        parser.read_string(unit.read_text())
        service, meta = parser["Service"], parser["Unit"]
        assert service["Restart"] == "on-failure" and service["User"] == "zentrack"
        assert service["WorkingDirectory"] == "/etc/zentrack"
        assert service["NoNewPrivileges"] == "yes" and service["ProtectSystem"] == "strict"
        assert service["ExecStart"].startswith(f"{VENV_ZENTRACK} ")
        if unit.name != "zentrack-router.service":
            assert "zentrack-router.service" in meta["After"].split()
            assert "--zenoh-mode client" in service["ExecStart"]
        assert ("ReadWritePaths" in service) == (unit.name == "zentrack-recorder.service")
    names = [u.name for u in units(out)]
    assert {"zentrack-controller-0.service", "zentrack-controller-1.service"} <= set(names)
    start = (out / "host-a" / "start.sh").read_text()
    order = [line.split()[1] for line in start.splitlines() if line.startswith("start ")]
    assert order == ["router", "recorder", "planner", "controller-0", "controller-1"]
    assert "--robots r1" in start and "--robots r2" in start


def systemd_analyze_unavailable() -> str | None:
    if shutil.which("systemd-analyze") is None:
        return "no systemd-analyze on this machine"
    probe = subprocess.run(["systemd-analyze", "--version"], capture_output=True, text=True, timeout=10)
    return None if probe.returncode == 0 else f"systemd-analyze --version failed: {probe.stderr.strip()}"


@pytest.mark.system  # systemd-analyze and openssl processes
@pytest.mark.timeout(60)
def test_the_rendered_units_pass_systemd_analyze_verify(tmp_path: Path) -> None:
    reason = systemd_analyze_unavailable()
    if reason:
        pytest.skip(reason)
    # verify checks that ExecStart's executable exists and that WorkingDirectory is absolute; it does not look
    # the User up. The venv's zentrack and a folder that exists make both real.
    out = render(tmp_path, "mtls", options=f'directory = "{tmp_path}"\n')
    verified = subprocess.run(
        ["systemd-analyze", "verify", *map(str, units(out))], capture_output=True, text=True, timeout=60
    )
    # verify warns on stderr (an unknown key, a bad value) and still exits 0: both must be clean.
    assert verified.returncode == 0 and verified.stdout + verified.stderr == "", verified.stdout + verified.stderr
    # The same check finds a broken unit: a misspelt key, a bad value, a missing executable.
    broken = tmp_path / "broken.service"
    text = units(out)[0].read_text().replace("Restart=on-failure", "Restart=sometimes\nNoNewPrivilege=yes")
    broken.write_text(text.replace(str(VENV_ZENTRACK), "/nonexistent/zentrack"))
    found = subprocess.run(["systemd-analyze", "verify", str(broken)], capture_output=True, text=True, timeout=60)
    report = found.stdout + found.stderr
    assert "restart specifier" in report and "NoNewPrivilege" in report and "/nonexistent/zentrack" in report, report
    relative = tmp_path / "relative.service"
    relative.write_text(units(out)[0].read_text().replace(f"WorkingDirectory={tmp_path}", "WorkingDirectory=etc/zt"))
    found = subprocess.run(["systemd-analyze", "verify", str(relative)], capture_output=True, text=True, timeout=60)
    assert found.returncode != 0 and "path is not absolute" in found.stdout + found.stderr, found
