"""Fieldbus drivers (CAN / CiA 402, Modbus) and their simulated devices."""
