"""What the simulated drive needs of CiA 301 (CANopen application layer): the pre-defined
connection set, NMT, the SDO protocol's command specifiers, the abort codes it answers with,
and the CiA 301 / 402 object indices it serves. From the standard, not from the master."""

from __future__ import annotations

# ---------------------------------------------------------------- pre-defined connection set
NMT = 0x000
SYNC = 0x080
EMCY = 0x080  # + node id
TPDO = (0x180, 0x280, 0x380, 0x480)  # + node id
RPDO = (0x200, 0x300, 0x400, 0x500)  # + node id
SDO_TX = 0x580  # server -> client, + node id
SDO_RX = 0x600  # client -> server, + node id
HEARTBEAT = 0x700  # + node id

# ---------------------------------------------------------------- NMT
NMT_COMMANDS = {
    0x01: "start",
    0x02: "stop",
    0x80: "enter pre-operational",
    0x81: "reset node",
    0x82: "reset communication",
}
BOOT_UP, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
NMT_STATES = {BOOT_UP: "boot-up", STOPPED: "stopped", OPERATIONAL: "operational",
              PRE_OPERATIONAL: "pre-operational"}  # fmt: skip

# ---------------------------------------------------------------- SDO (client command specifier)
CCS_DOWNLOAD_SEGMENT = 0
CCS_INITIATE_DOWNLOAD = 1
CCS_INITIATE_UPLOAD = 2
CCS_UPLOAD_SEGMENT = 3
CS_ABORT = 4
CCS_BLOCK_UPLOAD = 5
CCS_BLOCK_DOWNLOAD = 6
# server command specifiers
SCS_UPLOAD_SEGMENT = 0
SCS_DOWNLOAD_SEGMENT = 1
SCS_INITIATE_UPLOAD = 2
SCS_INITIATE_DOWNLOAD = 3

# abort codes the drive answers with
ABORT_TOGGLE = 0x05030000
ABORT_COMMAND = 0x05040001  # command specifier not valid or unknown
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_LENGTH_MISMATCH = 0x06070010
ABORT_LENGTH_HIGH = 0x06070012
ABORT_LENGTH_LOW = 0x06070013
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_HIGH = 0x06090031
ABORT_VALUE_LOW = 0x06090032
ABORT_GENERAL = 0x08000000
ABORT_DEVICE_STATE = 0x08000022

# ---------------------------------------------------------------- objects the drive serves
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
HEARTBEAT_TIME = 0x1017
IDENTITY = 0x1018
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
PDO_INVALID = 0x80000000  # COB-ID bit 31
SYNC_LOSS_TIMEOUT = 0x2000  # this drive's own (manufacturer) object

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
FAULT_REACTION_OPTION = 0x605E
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_DEMAND = 0x6062
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
FOLLOWING_ERROR_TIMEOUT = 0x6066
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
SOFTWARE_LIMIT = 0x607D
MAX_PROFILE_VELOCITY = 0x607F
QUICK_STOP_DECELERATION = 0x6085
VELOCITY_OFFSET = 0x60B1
INTERPOLATION_PERIOD = 0x60C2
MAX_ACCELERATION = 0x60C5
FOLLOWING_ERROR_ACTUAL = 0x60F4

MODE_CSP = 8

# EMCY error codes the drive raises (CiA 301 / 402) and the error register bit of each class
EMCY_FOLLOWING_ERROR = 0x8611
EMCY_HEARTBEAT_OR_SYNC_LOSS = 0x8130  # life guard / heartbeat error (here: SYNC lost)
EMCY_PDO_LENGTH = 0x8210
ERROR_REGISTER_BITS = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}  # current, voltage, temp, comm
ERROR_REGISTER_GENERIC, ERROR_REGISTER_MANUFACTURER = 0x01, 0x80


def is_pdo_mapping(index: int) -> bool:
    return RPDO_MAP <= index <= 0x17FF or TPDO_MAP <= index <= 0x1BFF


def is_pdo_comm(index: int) -> bool:
    return RPDO_COMM <= index <= 0x15FF or TPDO_COMM <= index <= 0x19FF


def error_register(code: int) -> int:
    """0x1001 for an EMCY error code: the generic bit plus the class's bit."""
    if code >= 0xFF00:
        return ERROR_REGISTER_GENERIC | ERROR_REGISTER_MANUFACTURER
    return ERROR_REGISTER_GENERIC | ERROR_REGISTER_BITS.get(code >> 12, 0)
