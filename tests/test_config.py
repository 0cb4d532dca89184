"""Validation of ControllerParams, WheelModel, RobotLimits and RobotSpec.

Every Struct validates itself in __post_init__: direct construction raises
ConfigError, decoding (JSON, TOML) raises msgspec.ValidationError; both name
the offending field.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zentrack.schemas.choices import choices_at
from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec, WheelModel
from zentrack.schemas.errors import ConfigError, ZentrackError
from zentrack.schemas.fleet import FleetConfig, decode_fleet, load_fleet_refusing_invalid_robots

CONTROLLER_FIELDS = ["A", "B", "D", "c_e", "a_max", "beta_max", "dt", "omega_p_max"]
WHEEL_FIELDS = ["radius", "wheel_base", "wheel_accel_max"]
LIMIT_FIELDS = ["a_max", "beta_max"]
SPEC_FLOAT_FIELDS = ["x0", "y0", "theta0", "v_ref", "ex0", "ey0", "etheta0", "v0", "omega0"]

NON_POSITIVE = [-1.0, 0.0, -0.0, -1e-300]
NON_FINITE = [math.nan, math.inf, -math.inf]
TOML_NON_FINITE = ["nan", "inf", "-inf", "+inf"]


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)
    assert issubclass(ConfigError, ZentrackError)


# --------------------------------------------------------------------------- ControllerParams


def test_controller_defaults_decode_from_empty_documents() -> None:
    assert msgspec.json.decode(b"{}", type=ControllerParams) == ControllerParams()
    assert msgspec.toml.decode(b"", type=ControllerParams) == ControllerParams()


def test_controller_round_trip() -> None:
    params = ControllerParams(A=5.0, c_e=0.3, dt=0.05, omega_p_max=2.0)
    assert msgspec.json.decode(msgspec.json.encode(params), type=ControllerParams) == params
    assert msgspec.toml.decode(msgspec.toml.encode(params), type=ControllerParams) == params


@pytest.mark.parametrize("value", NON_POSITIVE + NON_FINITE)
@pytest.mark.parametrize("field", CONTROLLER_FIELDS)
def test_controller_direct_construction_rejects(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=rf"controller\.{field}\b"):
        ControllerParams(**{field: value})


@pytest.mark.parametrize("value", [True, "1.0", None])
@pytest.mark.parametrize("field", ["A", "dt"])
def test_controller_direct_construction_rejects_non_numbers(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"controller\.{field}\b"):
        ControllerParams(**{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [-1, 0, -0.5, -1e-300])
@pytest.mark.parametrize("field", CONTROLLER_FIELDS)
def test_controller_json_rejects_non_positive(field: str, value: float) -> None:
    with pytest.raises(msgspec.ValidationError, match=rf"controller\.{field}\b"):
        msgspec.json.decode(msgspec.json.encode({field: value}), type=ControllerParams)


@pytest.mark.parametrize("value", TOML_NON_FINITE)
@pytest.mark.parametrize("field", CONTROLLER_FIELDS)
def test_controller_toml_rejects_non_finite(field: str, value: str) -> None:
    with pytest.raises(msgspec.ValidationError, match=rf"controller\.{field}\b.*finite"):
        msgspec.toml.decode(f"{field} = {value}\n".encode(), type=ControllerParams)


@pytest.mark.parametrize("field", CONTROLLER_FIELDS)
def test_controller_json_rejects_overflowing_number(field: str) -> None:
    # 1e400 overflows a double: refused (by msgspec's range check or as inf).
    with pytest.raises(msgspec.ValidationError, match=field):
        msgspec.json.decode(f'{{"{field}": 1e400}}'.encode(), type=ControllerParams)


def test_controller_dt_upper_bound() -> None:
    assert ControllerParams(dt=1.0).dt == 1.0
    with pytest.raises(ConfigError, match=r"controller\.dt"):
        ControllerParams(dt=1.5)
    with pytest.raises(msgspec.ValidationError, match=r"controller\.dt"):
        msgspec.toml.decode(b"dt = 2.0", type=ControllerParams)


@pytest.mark.parametrize(
    ("decode", "document"),
    [
        (msgspec.json.decode, b'{"A": 1.0, "gain": 2.0}'),
        (msgspec.toml.decode, b"A = 1.0\ngain = 2.0\n"),
    ],
)
def test_controller_rejects_unknown_fields(decode: object, document: bytes) -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown field `gain`"):
        decode(document, type=ControllerParams)  # type: ignore[operator]


@pytest.mark.parametrize("document", [b'{"A": "1"}', b'{"dt": true}', b'{"c_e": null}'])
def test_controller_rejects_wrong_types(document: bytes) -> None:
    field = document.split(b'"')[1].decode()
    with pytest.raises(msgspec.ValidationError, match=rf"\$\.{field}"):
        msgspec.json.decode(document, type=ControllerParams)


def test_controller_is_frozen_and_keyword_only() -> None:
    params = ControllerParams()
    with pytest.raises(AttributeError):
        params.A = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ControllerParams(1.0)  # type: ignore[misc]


@settings(max_examples=100, deadline=None, database=None)
@given(
    A=st.floats(1e-6, 1e6),
    c_e=st.floats(1e-6, 1e6),
    dt=st.floats(1e-6, 1.0),
)
def test_controller_accepts_any_positive_finite(A: float, c_e: float, dt: float) -> None:
    params = ControllerParams(A=A, c_e=c_e, dt=dt)
    assert msgspec.json.decode(msgspec.json.encode(params), type=ControllerParams) == params


# --------------------------------------------------------------------------- WheelModel, RobotLimits


@pytest.mark.parametrize("value", NON_POSITIVE + NON_FINITE)
@pytest.mark.parametrize("field", WHEEL_FIELDS)
def test_wheels_direct_construction_rejects(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=rf"wheels\.{field}\b"):
        WheelModel(**{field: value})


@pytest.mark.parametrize("value", NON_POSITIVE + NON_FINITE)
@pytest.mark.parametrize("field", LIMIT_FIELDS)
def test_limits_direct_construction_rejects(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=rf"limits\.{field}\b"):
        RobotLimits(**{field: value})


@pytest.mark.parametrize("field", WHEEL_FIELDS)
def test_nested_wheels_decode_rejects(field: str) -> None:
    with pytest.raises(msgspec.ValidationError, match=rf"wheels\.{field}\b"):
        msgspec.json.decode(msgspec.json.encode({"wheels": {field: -1.0}}), type=RobotLimits)
    with pytest.raises(msgspec.ValidationError, match=rf"wheels\.{field}\b.*finite"):
        msgspec.toml.decode(f"[wheels]\n{field} = nan\n".encode(), type=RobotLimits)


@pytest.mark.parametrize("field", LIMIT_FIELDS)
def test_limits_decode_rejects(field: str) -> None:
    with pytest.raises(msgspec.ValidationError, match=rf"limits\.{field}\b"):
        msgspec.json.decode(msgspec.json.encode({field: 0.0}), type=RobotLimits)
    with pytest.raises(msgspec.ValidationError, match=rf"limits\.{field}\b.*finite"):
        msgspec.toml.decode(f"{field} = -inf\n".encode(), type=RobotLimits)


def test_limits_and_wheels_reject_unknown_fields() -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown field `slip`"):
        msgspec.json.decode(b'{"slip": 1}', type=RobotLimits)
    with pytest.raises(msgspec.ValidationError, match="unknown field `track`"):
        msgspec.json.decode(b'{"wheels": {"track": 1}}', type=RobotLimits)
    with pytest.raises(msgspec.ValidationError, match="unknown field `track`"):
        msgspec.toml.decode(b"[wheels]\ntrack = 1\n", type=RobotLimits)


def test_limits_decode_with_wheels() -> None:
    limits = msgspec.toml.decode(b"a_max = 0.5\n[wheels]\nradius = 0.05\n", type=RobotLimits)
    assert limits == RobotLimits(a_max=0.5, wheels=WheelModel(radius=0.05))
    assert RobotLimits().wheels is None


# --------------------------------------------------------------------------- RobotSpec


def test_spec_defaults_are_the_paper_case() -> None:
    spec = RobotSpec(id="r1")
    assert spec.path == "line" and spec.angular_rate == 0.0
    assert (spec.ex0, spec.ey0, spec.etheta0, spec.v0, spec.omega0, spec.v_ref) == (0.0, 1.0, 0.523, 1.0, 0.0, 1.0)


def test_spec_angular_rate() -> None:
    assert RobotSpec(id="c", path="circle").angular_rate == 0.1  # the paper's circle
    assert RobotSpec(id="c", path="circle", omega_ref=-0.2).angular_rate == -0.2
    # v_ref / radius: 2 / 8 = 0.25; 1 / −5 = −0.2 (clockwise)
    assert RobotSpec(id="c", path="circle", v_ref=2.0, radius=8.0).angular_rate == 0.25
    assert RobotSpec(id="c", path="circle", radius=-5.0).angular_rate == -0.2
    assert RobotSpec(id="l", path="line", omega_ref=0.0).angular_rate == 0.0


def test_spec_circle_with_omega_and_radius_rejected() -> None:
    with pytest.raises(ConfigError, match=r"omega_ref or radius"):
        RobotSpec(id="c", path="circle", omega_ref=0.1, radius=10.0)
    with pytest.raises(msgspec.ValidationError, match=r"omega_ref or radius"):
        msgspec.json.decode(b'{"id": "c", "path": "circle", "omega_ref": 0.1, "radius": 10}', type=RobotSpec)


@pytest.mark.parametrize("kwargs", [{"radius": 5.0}, {"omega_ref": 0.1}, {"radius": 5.0, "omega_ref": 0.0}])
def test_spec_line_with_radius_or_rate_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError, match=r"robots\[l\].*(radius|omega_ref)"):
        RobotSpec(id="l", path="line", **kwargs)  # type: ignore[arg-type]
    with pytest.raises(msgspec.ValidationError, match=r"radius|omega_ref"):
        msgspec.json.decode(msgspec.json.encode({"id": "l", "path": "line", **kwargs}), type=RobotSpec)


@pytest.mark.parametrize("radius", [0.0, -0.0, math.nan, math.inf])
def test_spec_circle_bad_radius_rejected(radius: float) -> None:
    with pytest.raises(ConfigError, match=r"robots\[c\]\.radius"):
        RobotSpec(id="c", path="circle", radius=radius)


@pytest.mark.parametrize("omega", [math.nan, math.inf, -math.inf])
def test_spec_circle_non_finite_rate_rejected(omega: float) -> None:
    with pytest.raises(ConfigError, match=r"robots\[c\]\.omega_ref"):
        RobotSpec(id="c", path="circle", omega_ref=omega)


@pytest.mark.parametrize("bad_id", ["", "a b", "a/b", "a.b", "robot*", "x$", "tab\t", "key/**", "ä", "x" * 65])
def test_spec_bad_id_rejected(bad_id: str) -> None:
    with pytest.raises(ConfigError, match=r"robot id"):
        RobotSpec(id=bad_id)
    with pytest.raises(msgspec.ValidationError, match=r"robot id"):
        msgspec.json.decode(msgspec.json.encode({"id": bad_id}), type=RobotSpec)


@pytest.mark.parametrize("good_id", ["r1", "robot-7", "fleet_A-03", "X"])
def test_spec_good_id_accepted(good_id: str) -> None:
    assert RobotSpec(id=good_id).id == good_id


@pytest.mark.parametrize("value", NON_FINITE)
@pytest.mark.parametrize("field", SPEC_FLOAT_FIELDS)
def test_spec_non_finite_rejected(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=rf"robots\[r\]\.{field}\b"):
        RobotSpec(id="r", **{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize("field", SPEC_FLOAT_FIELDS)
def test_spec_toml_non_finite_rejected(field: str) -> None:
    with pytest.raises(msgspec.ValidationError, match=rf"robots\[r\]\.{field}\b"):
        msgspec.toml.decode(f'id = "r"\n{field} = nan\n'.encode(), type=RobotSpec)


def test_spec_decode_rejects_unknown_field_and_path() -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown field `speed`"):
        msgspec.json.decode(b'{"id": "r", "speed": 1}', type=RobotSpec)
    with pytest.raises(msgspec.ValidationError, match=r"\$\.path"):
        msgspec.json.decode(b'{"id": "r", "path": "ellipse"}', type=RobotSpec)
    with pytest.raises(msgspec.ValidationError, match="id"):
        msgspec.json.decode(b'{"path": "line"}', type=RobotSpec)


def test_spec_round_trip() -> None:
    spec = RobotSpec(id="c-1", path="circle", radius=-12.5, ex0=-1.0, ey0=2.0, etheta0=-3.0, v0=0.0, external=True)
    assert msgspec.json.decode(msgspec.json.encode(spec), type=RobotSpec) == spec
    # TOML has no null: the unset optional fields are left out.
    fields = {k: v for k, v in msgspec.structs.asdict(spec).items() if v is not None}
    assert msgspec.toml.decode(msgspec.toml.encode(fields), type=RobotSpec) == spec


def test_an_enum_like_field_of_a_fleet_file_lists_its_values_where_it_is(tmp_path: Path) -> None:
    """Every Literal field, however deep (a robot's path, [ros2] mode, a robot's ROS 2 command type), wherever
    msgspec refuses it: the whole file, or one robot table (--skip-invalid-robots)."""
    assert choices_at(FleetConfig, "$.robots[3].path") == ["circle", "idle", "line", "route", "trajectory"]
    assert choices_at(FleetConfig, "$.ros2.mode") == ["client", "peer"]
    assert choices_at(FleetConfig, "$.robots[0].ros2.cmd_vel_type") == ["Twist", "TwistStamped", "auto"]
    assert choices_at(FleetConfig, "$.robots[0].x0") == [] and choices_at(FleetConfig, "$.nosuch") == []
    text = 'name = "demo"\n\n[ros2]\nmode = "router"\n\n[[robots]]\nid = "r0"\npath = "cirlce"\n'
    with pytest.raises(ConfigError) as caught:
        decode_fleet(text, source="fleet.toml")
    assert str(caught.value) == (
        "fleet.toml:4: Invalid enum value 'router' - at `$.ros2.mode`: expected one of 'client', 'peer'"
    )
    file = tmp_path / "fleet.toml"
    file.write_text(text.replace("router", "peer") + '\n[[robots]]\nid = "r1"\n')
    _, refused = load_fleet_refusing_invalid_robots(file)
    assert refused == [
        f"{file}:6: robot 'r0' refused: Invalid enum value 'cirlce' - at `$.path`: "
        "expected one of 'circle', 'idle', 'line', 'route', 'trajectory'"
    ]
