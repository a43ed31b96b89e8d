"""Register map: the default map is the docs/plc.md contract exactly; parsing errors are one
line naming the entry; conversions round-trip, and the driver's packing agrees with the
simulated PLC's own reading of the map (written apart, from the contract)."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import yaml

from drivers.modbus_plc.backend import missing_line_signals
from drivers.modbus_plc.regmap import DEFAULT_MAP_PATH, Point, RegisterMap, default_map
from drivers.sim_plc import MapError, PlcMap
from stack.errors import ConfigError
from stack.scenario import parse_section

DOCS = Path(__file__).resolve().parents[1] / "docs" / "plc.md"


def _map() -> dict:
    return yaml.safe_load(DEFAULT_MAP_PATH.read_text())


def _parse(data: dict) -> RegisterMap:
    return parse_section(RegisterMap, data, "cell.yaml: hardware.valve.register_map")


def _error(data: dict) -> str:
    with pytest.raises(ConfigError) as info:
        _parse(data)
    text = str(info.value)
    assert "\n" not in text
    return text


def test_default_map_parses_and_groups_feedback_in_contiguous_blocks():
    m = default_map()
    blocks = {(b.table, b.address, b.count) for b in m.read_blocks()}
    assert blocks == {("discrete_input", 0, 4), ("input_register", 0, 4)}
    assert set(m.command_points()) >= {"valve_open", "heartbeat", "flow_setpoint"}


def test_overlapping_addresses_are_refused_naming_both_entries():
    data = _map()
    data["feedback"]["paint_pressure"]["address"] = 1  # inside flow's float32 (0-1)
    text = _error(data)
    assert "feedback.paint_pressure" in text and "feedback.flow" in text
    assert "input_register 1" in text


def test_same_address_in_different_tables_is_fine():
    data = _map()
    data["commands"]["valve_open"] = {"table": "coil", "address": 7}
    data["feedback"]["valve_open"] = {"table": "discrete_input", "address": 0}
    _parse(data)


@pytest.mark.parametrize(
    ("path", "value", "expect"),
    [
        (("feedback", "flow", "table"), "analog_input", "feedback.flow.table"),
        (("feedback", "flow", "type"), "float64", "feedback.flow.type"),
        (("feedback", "fault_code", "address"), 65536, "feedback.fault_code.address"),
        (("feedback", "fault_code", "address"), -1, "feedback.fault_code.address"),
        (("feedback", "flow", "address"), 65535, "runs past address 65535"),
        (("feedback", "door_closed", "type"), "uint16", "does not fit table discrete_input"),
        (("commands", "flow_setpoint", "scale"), 0, "scale"),
        (("commands", "valve_open", "table"), "discrete_input", "read-only"),
        (("feedback", "flow", "word_order"), "middle", "word_order"),
    ],
)
def test_bad_entries_are_one_line_errors_naming_the_key(path, value, expect):
    data = copy.deepcopy(_map())
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    text = _error(data)
    assert text.startswith("cell.yaml: hardware.valve.register_map")
    assert expect in text


def test_missing_required_signal_and_unknown_key_are_refused():
    data = _map()
    del data["commands"]["heartbeat"]
    assert "commands.heartbeat" in _error(data)
    data = _map()
    data["feedback"]["valve_opened"] = data["feedback"].pop("valve_open")
    assert "valve_open" in _error(data)


@pytest.mark.parametrize("kind", ["uint16", "int16", "uint32", "int32", "float32"])
@pytest.mark.parametrize("words", ["big", "little"])
@pytest.mark.parametrize("bytes_", ["big", "little"])
def test_register_values_round_trip_with_scale_and_orders(kind, words, bytes_):
    p = Point(
        table="holding_register",
        address=10,
        type=kind,
        word_order=words,
        byte_order=bytes_,
        scale=100,
        unit="bar",
    )
    value = -3.21 if kind.startswith("int") else 3.21
    regs = p.encode(value)
    assert len(regs) == p.width and all(0 <= r <= 0xFFFF for r in regs)
    assert p.decode(regs) == pytest.approx(value, abs=1e-6)


def test_word_and_byte_order_change_the_wire_layout():
    big = Point(table="input_register", address=0, type="uint32")
    words = Point(table="input_register", address=0, type="uint32", word_order="little")
    both = Point(
        table="input_register", address=0, type="uint32", word_order="little", byte_order="little"
    )
    assert big.encode(0x12345678) == [0x1234, 0x5678]
    assert words.encode(0x12345678) == [0x5678, 0x1234]
    assert both.encode(0x12345678) == [0x7856, 0x3412]


def test_values_out_of_the_type_range_are_refused():
    p = Point(table="holding_register", address=0, type="uint16", scale=10000)
    with pytest.raises(ValueError, match="outside uint16"):
        p.encode(7.0)  # 70 000 counts
    with pytest.raises(ValueError, match="finite"):
        p.encode(float("nan"))


def _docs_table(heading: str) -> dict[str, dict]:
    """The signals of one table of docs/plc.md's register contract: name -> entry."""
    text = DOCS.read_text(encoding="utf-8")
    section = text.split(heading, 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 5 or not cells[0].startswith("`"):
            continue
        name, table, address, kind, scale = cells[:5]
        entry = {"table": table.replace(" ", "_"), "address": int(address.split("-")[0])}
        if kind != "bool":
            entry["type"] = kind
        factor = re.match(r"([0-9]+) /", scale)
        if factor and int(factor.group(1)) != 1:
            entry["scale"] = int(factor.group(1))
        out[name.strip("`")] = entry
    return out


def test_default_map_is_exactly_the_documented_contract():
    """Issue 19.5: a PLC programmed to the docs/plc.md tables is what the default map reads
    and writes; the optional entries of the contract are not in it."""
    data = _map()
    for direction, heading in (("commands", "### Commands"), ("feedback", "### Feedback")):
        documented = _docs_table(heading)
        assert set(data[direction]) == set(documented), direction
        for name, entry in documented.items():
            got = {k: v for k, v in data[direction][name].items() if k != "unit"}
            assert got == entry, f"{direction}.{name}"
    optional = _docs_table("### Optional entries")
    assert set(optional) == {"program_active", "cycle_done", "result_code", "part_present",
                             "cycle_start", "operator_reset"}  # fmt: skip
    assert not set(optional) & (set(data["commands"]) | set(data["feedback"]))


def test_missing_line_signals_are_listed_for_deploy_check():
    assert missing_line_signals(default_map()) == [
        "feedback.part_present", "feedback.cycle_start", "feedback.operator_reset",
        "commands.cycle_done", "commands.result_code",
    ]  # fmt: skip
    data = _map()
    data["commands"].update(cycle_done={"table": "coil", "address": 3},
                            result_code={"table": "holding_register", "address": 4,
                                         "type": "uint16"})  # fmt: skip
    data["feedback"].update({n: {"table": "discrete_input", "address": a}
                             for n, a in (("part_present", 4), ("cycle_start", 5),
                                          ("operator_reset", 6))})  # fmt: skip
    assert missing_line_signals(_parse(data)) == []


@pytest.mark.parametrize("kind", ["uint16", "int16", "uint32", "int32", "float32"])
@pytest.mark.parametrize("words", ["big", "little"])
@pytest.mark.parametrize("bytes_", ["big", "little"])
def test_driver_and_simulated_plc_agree_on_the_wire_layout(kind, words, bytes_):
    """Two readings of one map entry, written apart (pymodbus' helpers in the driver, struct
    in the simulated PLC): the registers one packs, the other unpacks to the same value."""
    entry = {"table": "holding_register", "address": 10, "type": kind, "word_order": words,
             "byte_order": bytes_, "scale": 100}  # fmt: skip
    point = Point(**entry)
    data = _map()
    data["commands"]["x"] = entry
    signal = PlcMap.parse(data).command("x")
    value = -3.21 if kind.startswith("int") else 3.21
    assert signal.unpack(point.encode(value)) == pytest.approx(value, abs=1e-6)
    assert point.decode(signal.pack(value)) == pytest.approx(value, abs=1e-6)


def test_the_simulated_plc_reads_the_default_map_and_refuses_what_it_cannot_serve():
    plc_map = PlcMap.load(DEFAULT_MAP_PATH)
    assert plc_map.command("valve_open").where() == "coil 0"
    assert plc_map.feedback("flow").where() == "input_register 0-1"
    data = _map()
    data["commands"]["valve_open"]["table"] = "discrete_input"
    with pytest.raises(MapError, match="read-only"):
        PlcMap.parse(data)
    data = _map()
    data["feedback"]["paint_pressure"]["address"] = 1
    with pytest.raises(MapError, match="overlaps"):
        PlcMap.parse(data)
    data = _map()
    del data["feedback"]["plc_ready"]
    with pytest.raises(MapError, match="feedback.plc_ready is required"):
        PlcMap.parse(data)
