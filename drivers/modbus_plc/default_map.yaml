# The register map of the PLC contract (docs/plc.md), exactly: what a PLC programmed to the
# documented tables serves. Addresses are 0-based, as on the wire; raw register value =
# engineering value × scale. Optional entries of the contract that are not here (add them to
# the cell's register_map when the PLC has them): the program handshake program_active, and
# the production line's cycle_done, result_code, part_present, cycle_start, operator_reset
# (needed by `spraystack deploy serve` only).
commands:
  valve_open:             {table: coil, address: 0}
  atomising_air_on:       {table: coil, address: 1}
  fan_air_on:             {table: coil, address: 2}
  flow_setpoint:          {table: holding_register, address: 0, type: uint16, scale: 10000, unit: fraction}
  atomising_air_setpoint: {table: holding_register, address: 1, type: uint16, scale: 10000, unit: fraction}
  fan_air_setpoint:       {table: holding_register, address: 2, type: uint16, scale: 10000, unit: fraction}
  heartbeat:              {table: holding_register, address: 3, type: uint16}
feedback:
  valve_open:             {table: discrete_input, address: 0}
  estop_chain_closed:     {table: discrete_input, address: 1}
  door_closed:            {table: discrete_input, address: 2}
  plc_ready:              {table: discrete_input, address: 3}
  flow:                   {table: input_register, address: 0, type: float32, unit: fraction}
  paint_pressure:         {table: input_register, address: 2, type: uint16, scale: 100, unit: bar}
  fault_code:             {table: input_register, address: 3, type: uint16}
