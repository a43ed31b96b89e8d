"""CiA 301 / CiA 402 object indices and COB-IDs the master uses, and the texts of EMCY and
SDO abort codes (canopen's, and the drive profile's codes canopen does not name).

The driver reports every device problem as one line naming the joint and what the code
means, so an operator does not need the standard at hand.
"""

from __future__ import annotations

from canopen.emcy import EmcyError
from canopen.sdo import SdoAbortedError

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

NMT_STATE_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

# ---------------------------------------------------------------- texts
#: codes canopen's ``EmcyError.DESCRIPTIONS`` does not name (it names the CiA 301 classes
#: only): the drive profile's and CiA 301's communication codes a CiA 402 drive raises
DRIVE_EMCY_TEXTS: dict[int, str] = {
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
}


def emcy_text(code: int) -> str:
    """What an EMCY error code means: the drive code's own text, else the CiA 301 class as
    canopen names it."""
    if code in DRIVE_EMCY_TEXTS:
        return DRIVE_EMCY_TEXTS[code]
    description = EmcyError(code, 0, b"", 0.0).get_desc()
    return f"{description.lower()} error" if description else "unknown error code"


def sdo_abort_text(code: int) -> str:
    """What an SDO abort code means (canopen's ``SdoAbortedError.CODES``)."""
    return SdoAbortedError.CODES.get(code, "unknown abort code")
