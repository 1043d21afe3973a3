"""Error codes shared by the firmware, the drivers and the action results.

One table for the whole cell so that a code means the same thing on the wire, in a driver
exception and in a dose record.
"""

OK = 0
BAD_FRAME = 1
BAD_CHECKSUM = 2
UNKNOWN_COMMAND = 3
BAD_ARGUMENT = 4
BUSY = 5
ESTOP = 6
NOT_HOMED = 7
TIMEOUT = 8
DISCONNECTED = 9
STALL = 10
LIMIT_SWITCH_FAULT = 11
OVERSHOOT = 12
OUT_OF_RANGE = 13
EMPTY = 20
LOADCELL_FAULT = 21
UNSTABLE_READING = 22
DRAWER_JAMMED = 30
TAG_UNREADABLE = 31
TAG_MISMATCH = 32
GRASP_FAILED = 33
CANCELLED = 40
EXPIRED = 41  # the master's: the container's lot is past its expiry date
DEVICE_FAULT = 50  # the device node is out of service (as the actions' DEVICE_FAULT)
INTERNAL = 99

ERROR_TEXT = {
    OK: "ok",
    BAD_FRAME: "malformed frame",
    BAD_CHECKSUM: "checksum mismatch",
    UNKNOWN_COMMAND: "unknown command",
    BAD_ARGUMENT: "bad or missing argument",
    BUSY: "device busy with another command",
    ESTOP: "emergency stop latched; send RESET",
    NOT_HOMED: "axis not homed",
    TIMEOUT: "no reply within timeout",
    DISCONNECTED: "serial link disconnected",
    STALL: "motor stalled: steps done but limit switch not reached",
    LIMIT_SWITCH_FAULT: "limit switch fault",
    OVERSHOOT: "limit switch reached before the planned step count",
    OUT_OF_RANGE: "target out of range",
    EMPTY: "no weight gain: container empty",
    LOADCELL_FAULT: "load cell fault",
    UNSTABLE_READING: "load cell reading did not settle",
    DRAWER_JAMMED: "drawer jammed",
    TAG_UNREADABLE: "container tag unreadable",
    TAG_MISMATCH: "container tag does not match",
    GRASP_FAILED: "claw grasped nothing",
    CANCELLED: "cancelled",
    EXPIRED: "the container's lot is past its expiry date",
    DEVICE_FAULT: "device out of service",
    INTERNAL: "internal error",
}


class FirmwareError(Exception):
    """A controller refused or failed a command; `code` is one of the constants above."""

    def __init__(self, code: int, text: str = ""):
        self.code = int(code)
        self.text = text or ERROR_TEXT.get(self.code, "error")
        super().__init__(f"E{self.code}: {self.text}")


class DeviceError(Exception):
    """A host-side driver call failed. Names the port (or simulated device) and the command so
    that a log line alone tells which controller and which step went wrong. `fields` holds the
    rest of a failed long command's report (steps made, grams on the cell), as wire text."""

    def __init__(self, code: int, text: str = "", port: str = "", command: str = "",
                 fields: dict | None = None):
        self.code = int(code)
        self.text = text or ERROR_TEXT.get(self.code, "error")
        self.port = port
        self.command = command
        self.fields = dict(fields or {})
        where = ": ".join(part for part in (port, command) if part)
        super().__init__(f"{where + ': ' if where else ''}E{self.code} {self.text}")
