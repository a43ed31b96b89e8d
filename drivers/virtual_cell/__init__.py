"""The virtual cell: the simulated CiA 402 drives, the simulated PLC and the Drake-simulated
arm in a process of their own, reached only over a CAN bus and a Modbus TCP socket
(``spraystack virtual-cell``, docs/deploy.md)."""
