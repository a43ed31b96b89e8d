"""The CAN transport shared by the CAN master and the devices on its bus: the bus options
as a cell config names them, and the loopback bus (:mod:`.loopback`) that carries CAN frames
between processes of this machine and nowhere else."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: the loopback bus a config names instead of udp_multicast (served by :mod:`.loopback`)
LOOPBACK_BUS_HINT = "{interface: remote, channel: 'ws://127.0.0.1:PORT/'}"


class BusOptions(BaseModel):
    """The CAN interface as python-can opens it: ``interface`` (socketcan, pcan, kvaser,
    ixxat, vector, slcan, remote, virtual, ...), ``channel``, ``bitrate``; any other key goes
    to ``can.Bus`` as is (:meth:`can_kwargs`).

    ``udp_multicast`` is refused unless ``allow_off_host``: it sends every frame to a
    multicast group on the machine's network, so a simulated bus would reach the plant's
    network (and another engineer's simulation on it). The virtual cell's bus is
    ``{interface: remote, channel: ws://127.0.0.1:PORT/}``, on loopback only."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    interface: str
    channel: str | int
    bitrate: int = Field(1_000_000, gt=0, le=1_000_000)
    # a simulation spread over machines of a private test network: udp_multicast allowed
    allow_off_host: bool = False

    @model_validator(mode="after")
    def _on_host(self) -> BusOptions:
        if self.interface == "udp_multicast" and not self.allow_off_host:
            raise ValueError(
                "udp_multicast sends every frame out of this machine to a multicast group on "
                f"its network; use the loopback bus {LOOPBACK_BUS_HINT} (allow_off_host: true "
                "only for a simulation spread over machines of a private test network)"
            )
        return self

    def can_kwargs(self) -> dict:
        """The keyword arguments of ``can.Bus``."""
        return self.model_dump(exclude={"allow_off_host"})


__all__ = ["LOOPBACK_BUS_HINT", "BusOptions"]
