"""sitl --defaults: ArduPilot-format parameter files, read as ArduPilot reads a defaults file and refused,
line by line, where ArduPilot would silently skip or misread a line."""
from __future__ import annotations

import pytest

from sitl.main import main as sitl_main
from sitl.params import ParamFileError, ParamStore, load_param_files, read_param_file, vehicle_params
from sitl.vehicle_profile import load_profile

PROFILE = load_profile("qball2")


def store() -> ParamStore:
    return ParamStore(vehicle_params(PROFILE))


def test_every_format_the_common_tools_write_loads(tmp_path):
    """Mission Planner's NAME,VALUE with CRLF, MAVProxy's padded NAME VALUE, autotest's NAME = VALUE and tabs,
    ArduPilot's @READONLY; '#' comments and blank lines; a later line and a later file win."""
    a = tmp_path / "a.parm"
    a.write_bytes(b"#NOTE: a lab's defaults\r\nGUID_TIMEOUT,2.5\r\n\r\nLAND_SPEED       40.000000\r\n")
    b = tmp_path / "b.param"
    b.write_text("WPNAV_SPEED_UP = 150\nMAV_GCS_SYSID\t245\nDISARM_DELAY 3 @READONLY\nLAND_SPEED 60\n")
    s = store()
    said = load_param_files(s, [a, b])
    assert (s["GUID_TIMEOUT"], s["LAND_SPEED"], s["WPNAV_SPEED_UP"], s["MAV_GCS_SYSID"], s["DISARM_DELAY"]) == (
        2.5, 60.0, 150.0, 245.0, 3.0)
    assert said == [f"{a}: 2 parameters", f"{b}: 4 parameters"]
    assert [row[:2] for row in read_param_file(a)] == [(2, "GUID_TIMEOUT"), (4, "LAND_SPEED")]


def test_every_bad_line_is_named_with_its_line_and_nothing_is_set(tmp_path):
    bad = tmp_path / "bad.parm"
    bad.write_text("GUID_TIMEOUT 2.5\n"          # 1 good: still not applied
                   "NO_SUCH_PARAM 1\n"           # 2 unknown
                   "ANGLE_MAX 3000\n"            # 3 read-only here
                   "WPNAV_SPEED_UP 5\n"          # 4 out of range
                   "LAND_SPEED fast\n"           # 5 not a number
                   "GUID_OPTIONS nan\n"          # 6 not finite
                   "LAND_SPEED\n"                # 7 no value
                   "  # an indented comment\n"   # 8 ArduPilot would read a parameter named '#'
                   "THIS_NAME_IS_FAR_TOO_LONG 1\n")   # 9 longer than ArduPilot's 16
    s = store()
    before = dict(s.values)
    with pytest.raises(ParamFileError) as e:
        load_param_files(s, [bad])
    lines = str(e.value).splitlines()
    assert [int(line.split(":")[1]) for line in lines] == [5, 6, 7, 8, 9, 2, 3, 4]
    assert "unknown parameter 'NO_SUCH_PARAM'" in lines[5] and "read-only" in lines[6] and "outside" in lines[7]
    assert s.values == before


def test_sitl_refuses_to_start_on_a_bad_or_missing_defaults_file(tmp_path, capsys):
    bad = tmp_path / "bad.parm"
    bad.write_text("GUID_TIMEOUT 2.5\nLAND_SPEED fast\n")
    assert sitl_main(["--defaults", str(bad)]) == 2
    assert f"{bad}:2: LAND_SPEED: 'fast' is not a number" in capsys.readouterr().err
    assert sitl_main(["--defaults", str(tmp_path / "absent.parm")]) == 2
    assert "absent.parm" in capsys.readouterr().err
    binary = tmp_path / "binary.parm"
    binary.write_bytes(b"\xff\xfe\x00GUID")
    assert sitl_main(["--defaults", str(binary)]) == 2
    assert "not text" in capsys.readouterr().err


def test_the_parameter_metadata_documents_every_parameter_sitl_serves(tmp_path):
    """Read back with MAVProxy's own reader (`param help`'s): every parameter, its range and, where its note
    names one, its unit."""
    from MAVProxy.modules.lib.param_help import ParamHelp

    from sitl.param_metadata import units_of

    out = tmp_path / "apm.pdef.xml"
    assert sitl_main(["--param-metadata", str(out), "--direct"]) == 0
    helper = ParamHelp()
    helper.xml_filepath = str(out)
    tree = helper.param_help_tree()
    specs = vehicle_params(PROFILE, direct_enabled=True)
    assert sorted(tree) == sorted(p.name for p in specs)
    for p in specs:
        fields = {f.get("name"): str(f) for f in tree[p.name].field}
        assert fields["Range"] == f"{p.lo:g} {p.hi:g}"
        assert fields.get("Units") == units_of(p)
        assert ("ReadOnly" in fields) == p.read_only
    assert units_of(next(p for p in specs if p.name == "WPNAV_SPEED_UP")) == "cm/s"
