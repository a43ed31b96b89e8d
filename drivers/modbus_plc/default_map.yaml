# Register map of the demo paint-supply PLC (docs/plc.md). Addresses are 0-based, as on the
# wire; raw register value = engineering value × scale.
commands:
  valve_open:             {table: coil, address: 0}
  atomising_air_on:       {table: coil, address: 1}
  fan_air_on:             {table: coil, address: 2}
  flow_setpoint:          {table: holding_register, address: 0, type: uint16, scale: 10000, unit: fraction}
  atomising_air_setpoint: {table: holding_register, address: 1, type: uint16, scale: 10000, unit: fraction}
  fan_air_setpoint:       {table: holding_register, address: 2, type: uint16, scale: 10000, unit: fraction}
  heartbeat:              {table: holding_register, address: 3, type: uint16}
  cycle_done:             {table: coil, address: 3}
  result_code:            {table: holding_register, address: 4, type: uint16}
feedback:
  valve_open:             {table: discrete_input, address: 0}
  estop_chain_closed:     {table: discrete_input, address: 1}
  door_closed:            {table: discrete_input, address: 2}
  plc_ready:              {table: discrete_input, address: 3}
  flow:                   {table: input_register, address: 0, type: float32, unit: fraction}
  paint_pressure:         {table: input_register, address: 2, type: uint16, scale: 100, unit: bar}
  fault_code:             {table: input_register, address: 3, type: uint16}
  part_present:           {table: discrete_input, address: 4}
  cycle_start:            {table: discrete_input, address: 5}
  operator_reset:         {table: discrete_input, address: 6}
