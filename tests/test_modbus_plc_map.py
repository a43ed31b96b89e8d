"""Register map: parsing errors are one line naming the entry; conversions round-trip."""

from __future__ import annotations

import copy

import pytest
import yaml

from drivers.modbus_plc.regmap import DEFAULT_MAP_PATH, Point, RegisterMap, default_map
from stack.errors import ConfigError
from stack.scenario import parse_section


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
    assert blocks == {("discrete_input", 0, 7), ("input_register", 0, 4)}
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
