"""The services' settings: one Struct, in the fleet file's [services] table, overridden by flags."""

from __future__ import annotations

import pytest
import typer

from zentrack.cli.options import fleet_from
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet, encode_fleet
from zentrack.schemas.settings import SETTING_FLAGS, ServiceSettings

ROBOT = '\n[[robots]]\nid = "r1"\n'


def test_defaults_are_stated_once_and_every_setting_has_a_flag() -> None:
    settings = ServiceSettings()
    assert (settings.odometry_timeout, settings.reference_timeout, settings.command_timeout) == (0.5, 0.5, 0.5)
    assert SETTING_FLAGS["reference_timeout"] == "--reference-timeout"
    assert set(SETTING_FLAGS) == set(ServiceSettings.__struct_fields__)


def test_fleet_file_sets_them_and_they_round_trip() -> None:
    fleet = decode_fleet('name = "yard"\n[services]\nreference_timeout = 0.2\nflush_interval = 1.0\n' + ROBOT)
    assert fleet.services.reference_timeout == 0.2 and fleet.services.flush_interval == 1.0
    assert fleet.services.odometry_timeout == 0.5  # the rest keep their defaults
    assert decode_fleet(encode_fleet(fleet)) == fleet  # what the recorder stores is what the run used


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("reference_timeout = 0.0", r"<fleet>:3: Expected `float` > 0\.0 - at `\$\.services\.reference_timeout`"),
        ("command_timeout = -1.0", r"<fleet>:3: .* > 0\.0 - at `\$\.services\.command_timeout`"),
        ("resend_after = inf", r"<fleet>:3: .* <= 3600\.0 - at `\$\.services\.resend_after`"),
        ("flush = 0.5", r"<fleet>:3: Object contains unknown field `flush` - at `\$\.services`"),
    ],
)
def test_bad_settings_name_the_field_and_line(body: str, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected):
        decode_fleet(f'name = "yard"\n[services]\n{body}\n' + ROBOT)


def test_flags_override_the_file_and_are_checked(tmp_path: object) -> None:
    fleet = fleet_from(None, reference_timeout=0.2, odometry_timeout=None)
    assert fleet.services.reference_timeout == 0.2 and fleet.services.odometry_timeout == 0.5
    with pytest.raises(typer.BadParameter, match=r"> 0\.0") as raised:
        fleet_from(None, command_timeout=0.0)
    assert raised.value.param_hint == "--command-timeout"
