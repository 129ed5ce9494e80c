"""The CiA 402 drive state machine (IEC 61800-7-201, section "device control"): the drive's side
(``DriveStateMachine``, which the emulated drives run) and the master's side (``controlword_towards``,
the command that moves a drive one step towards OPERATION ENABLED). Pure logic."""

from __future__ import annotations

# statewords (statusword & STATE_MASK) of each state
NOT_READY = 0x0000
SWITCH_ON_DISABLED = 0x0040
READY_TO_SWITCH_ON = 0x0021
SWITCHED_ON = 0x0023
OPERATION_ENABLED = 0x0027
QUICK_STOP_ACTIVE = 0x0007
FAULT_REACTION_ACTIVE = 0x000F
FAULT = 0x0008
STATE_MASK = 0x006F
VOLTAGE_ENABLED = 0x0010

NAMES = {NOT_READY: "NOT READY TO SWITCH ON", SWITCH_ON_DISABLED: "SWITCH ON DISABLED",
         READY_TO_SWITCH_ON: "READY TO SWITCH ON", SWITCHED_ON: "SWITCHED ON",
         OPERATION_ENABLED: "OPERATION ENABLED", QUICK_STOP_ACTIVE: "QUICK STOP ACTIVE",
         FAULT_REACTION_ACTIVE: "FAULT REACTION ACTIVE", FAULT: "FAULT"}

# controlword commands
SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
ENABLE_OPERATION = 0x000F
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
DISABLE_OPERATION = 0x0007
FAULT_RESET = 0x0080


def state_of(statusword: int) -> int:
    word = int(statusword)
    for mask, state in ((0x004F, SWITCH_ON_DISABLED), (0x004F, NOT_READY), (0x004F, FAULT),
                        (0x004F, FAULT_REACTION_ACTIVE)):
        if word & mask == state:
            return state
    for state in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
        if word & STATE_MASK == state:
            return state
    return NOT_READY


def name(statusword: int) -> str:
    return NAMES.get(state_of(statusword), f"unknown (0x{int(statusword):04x})")


def controlword_towards(statusword: int) -> int:
    """The next command on the way to OPERATION ENABLED (fault reset first, if faulted)."""
    s = state_of(statusword)
    if s == FAULT:
        return FAULT_RESET
    if s in (SWITCH_ON_DISABLED, NOT_READY, QUICK_STOP_ACTIVE):
        return SHUTDOWN
    if s == READY_TO_SWITCH_ON:
        return SWITCH_ON
    return ENABLE_OPERATION  # SWITCHED_ON -> OPERATION ENABLED, and stay there


class DriveStateMachine:
    """The drive's side: feed it each controlword; ``statusword`` is what it reports.
    Torque is applied only in OPERATION ENABLED."""

    def __init__(self):
        self.state = SWITCH_ON_DISABLED
        self._last_cw = 0

    @property
    def statusword(self) -> int:
        return self.state | (VOLTAGE_ENABLED if self.state not in (SWITCH_ON_DISABLED, NOT_READY) else 0)

    @property
    def enabled(self) -> bool:
        return self.state == OPERATION_ENABLED

    def fault(self) -> None:
        self.state = FAULT

    def command(self, controlword: int) -> None:
        cw, rising_reset = int(controlword), bool(controlword & FAULT_RESET) and not (self._last_cw & FAULT_RESET)
        self._last_cw = cw
        s = self.state
        if s == FAULT:
            if rising_reset:
                self.state = SWITCH_ON_DISABLED
            return
        if cw & 0x0002 == 0:  # disable voltage
            self.state = SWITCH_ON_DISABLED
        elif cw & 0x0004 == 0:  # quick stop
            self.state = QUICK_STOP_ACTIVE if s == OPERATION_ENABLED else SWITCH_ON_DISABLED
        elif cw & 0x000F == SHUTDOWN:
            if s in (SWITCH_ON_DISABLED, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
                self.state = READY_TO_SWITCH_ON
        elif cw & 0x000F == SWITCH_ON:
            if s == READY_TO_SWITCH_ON:
                self.state = SWITCHED_ON
            elif s == OPERATION_ENABLED:
                self.state = SWITCHED_ON  # disable operation
        elif cw & 0x000F == ENABLE_OPERATION:
            if s == SWITCHED_ON:
                self.state = OPERATION_ENABLED
            elif s == QUICK_STOP_ACTIVE:
                self.state = OPERATION_ENABLED
