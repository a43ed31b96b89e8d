"""Spray valve, paint supply and cell I/O on a PLC over Modbus (TCP, RTU, TLS)."""
