"""CiA 301 / CiA 402 object indices, COB-IDs and the texts for EMCY and SDO abort codes.

The driver reports every device problem as one line naming the joint and what the code
means, so an operator does not need the standard at hand.
"""

from __future__ import annotations

# ---------------------------------------------------------------- CiA 301 communication
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
HEARTBEAT_PRODUCER = 0x1017
IDENTITY = 0x1018  # sub 1 vendor id, 2 product code, 3 revision, 4 serial
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00

# ---------------------------------------------------------------- CiA 402 drive profile
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
FAULT_REACTION_OPTION = 0x605E
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_DEMAND = 0x6062
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
FOLLOWING_ERROR_TIMEOUT = 0x6066
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
SOFTWARE_POSITION_LIMIT = 0x607D  # sub 1 min, sub 2 max
MAX_PROFILE_VELOCITY = 0x607F
QUICK_STOP_DECELERATION = 0x6085
VELOCITY_OFFSET = 0x60B1
INTERPOLATION_TIME_PERIOD = 0x60C2  # sub 1 value, sub 2 index (10^index s)
MAX_ACCELERATION = 0x60C5
FOLLOWING_ERROR_ACTUAL = 0x60F4
SUPPORTED_MODES = 0x6502

MODE_CSP = 8

# ---------------------------------------------------------------- function codes
NMT_COB = 0x000
SYNC_COB = 0x080
EMCY_BASE = 0x080  # + node id
RPDO1_BASE = 0x200
TPDO1_BASE = 0x180
SDO_TX_BASE = 0x580  # server -> client
SDO_RX_BASE = 0x600  # client -> server
HEARTBEAT_BASE = 0x700

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
NMT_STATE_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

# ---------------------------------------------------------------- EMCY codes (CiA 301/402)
EMCY_TEXTS: dict[int, str] = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature of the device",
    0x4310: "drive over-temperature",
    0x5530: "EEPROM / data storage fault",
    0x6010: "software reset (watchdog)",
    0x7121: "motor blocked",
    0x7305: "incremental sensor 1 fault (encoder)",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus off",
    0x8210: "PDO not processed due to length error",
    0x8611: "following error",
    0x8612: "reference limit (software position limit)",
    0xFF00: "manufacturer specific",
}

_EMCY_CLASSES = (  # code & mask == prefix: the class named by CiA 301
    (0xFF00, 0xFF00, "device specific"),
    (0x8000, 0xF000, "monitoring"),
    (0x7000, 0xF000, "additional modules"),
    (0x6000, 0xF000, "device software"),
    (0x5000, 0xF000, "device hardware"),
    (0x4000, 0xF000, "temperature"),
    (0x3000, 0xF000, "voltage"),
    (0x2000, 0xF000, "current"),
    (0x1000, 0xF000, "generic error"),
)


def emcy_text(code: int) -> str:
    """What an EMCY error code means (the exact code, else its CiA 301 class)."""
    if code in EMCY_TEXTS:
        return EMCY_TEXTS[code]
    if code & 0xFF00 == 0xFF00:
        return "manufacturer specific"
    for prefix, mask, text in _EMCY_CLASSES:
        if code & mask == prefix:
            return f"{text} error"
    return "unknown error code"


# ---------------------------------------------------------------- SDO abort codes (CiA 301)
SDO_ABORT_TEXTS: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid or unknown",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed the PDO length",
    0x06040043: "general parameter incompatibility",
    0x06040047: "general internal incompatibility in the device",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "value range of parameter exceeded (write access only)",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x06090036: "maximum value is less than minimum value",
    0x060A0023: "resource not available: SDO connection",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred because of local control",
    0x08000022: "data cannot be transferred because of the present device state",
    0x08000023: "object dictionary not present or dynamic generation failed",
    0x08000024: "no data available",
}


def sdo_abort_text(code: int) -> str:
    return SDO_ABORT_TEXTS.get(code, "unknown abort code")
