"""The vehicle's parameter documentation as ArduPilot publishes it for ground stations: an apm.pdef.xml file.

ArduPilot sends no parameter metadata over MAVLink (PARAM_VALUE carries a name, a value and a type; its
MAVLink FTP @PARAM/param.pck adds defaults, not units). Its build writes the documentation of every
parameter to apm.pdef.xml (Tools/autotest/param_metadata), and ground stations read that file:
MAVProxy from ~/.mavproxy/<Vehicle>.xml or `param set_xml_filepath FILE`, Mission Planner and
QGroundControl from their own copies. `sitl --param-metadata FILE` writes the same format for this
vehicle, from sitl/params.py's table: each parameter's description, its range, its units (the
[unit] its note names) and whether it is read-only here.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from sitl.params import REAL32, ParamSpec

# ArduPilot files its vehicle parameters under the vehicle's name, "ArduCopter:NAME" (what MAVProxy splits on).
VEHICLE = "ArduCopter"
OWN_PREFIX = "QB_"   # this vehicle's own parameters (sitl/params.py)
_UNIT = re.compile(r"\s*\[([^\]]+)\]")


def units_of(spec: ParamSpec) -> str | None:
    """The unit a note names in brackets ("climb rate at thrust 1 [cm/s]" -> "cm/s"), or None."""
    m = _UNIT.search(spec.note)
    return m.group(1) if m else None


def pdef_xml(specs: list[ParamSpec]) -> bytes:
    """An apm.pdef.xml document for these parameters: this vehicle's own (QB_*) as a library group, as
    ArduPilot files a library's parameters under their prefix, the rest under the vehicle."""
    root = ET.Element("paramfile")
    vehicle = ET.SubElement(ET.SubElement(root, "vehicles"), "parameters", name=VEHICLE)
    own = ET.SubElement(ET.SubElement(root, "libraries"), "parameters", name=OWN_PREFIX)
    for spec in specs:
        human = _UNIT.sub("", spec.note, count=1)
        doc = human + ("" if spec.ptype == REAL32 else " (an integer)") + \
            (" Read-only in sitl: set by its flags or the vehicle profile." if spec.read_only else "")
        mine = spec.name.startswith(OWN_PREFIX)
        p = ET.SubElement(own if mine else vehicle, "param", name=spec.name if mine else f"{VEHICLE}:{spec.name}",
                          humanName=human[:1].upper() + human[1:], documentation=doc, user="Standard")
        ET.SubElement(p, "field", name="Range").text = f"{spec.lo:g} {spec.hi:g}"
        unit = units_of(spec)
        if unit is not None:
            ET.SubElement(p, "field", name="Units").text = unit
        if spec.ptype != REAL32:
            ET.SubElement(p, "field", name="Increment").text = "1"
        if spec.read_only:
            ET.SubElement(p, "field", name="ReadOnly").text = "True"
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
