"""Bit sets carried in the messages (``s2s_shm::flags``): plain u32 fields."""

import enum


class LimitFlags(enum.IntFlag):
    """Which safety limits fired on one tick (``StepRecord.limit_flags``)."""

    NON_FINITE = 1 << 0
    STEP_CLAMPED = 1 << 1
    STEP_REJECTED = 1 << 2
    BOX = 1 << 3
    FLOOR = 1 << 4
    GRIPPER = 1 << 5
    HOLD = 1 << 6
    FAULT = 1 << 7
    STALE_ACTION = 1 << 8
    RESEEDED = 1 << 9
    RESETTING = 1 << 10
    EPISODE_ENDED = 1 << 11
    REACH = 1 << 12
    HOME_PATH = 1 << 13
    FORCE_LIMITED = 1 << 14


class StatusFlags(enum.IntFlag):
    """Controller status bits (``Observation.status_flags``, ``ControllerStatus.status_flags``)."""

    SERVOING = 1 << 0
    HOLDING = 1 << 1
    FAULT = 1 << 2
    RESETTING = 1 << 3
    STATE_STALE = 1 << 4
    LEARNER_MAY_CLEAR = 1 << 5
    STOPPED = 1 << 6
    ROBOT_CLOCK = 1 << 7
    REQUEST_PENDING = 1 << 8
    OPERATOR_REQUIRED = 1 << 9


class FaultFlags(enum.IntFlag):
    """Why the controller is in fault (``ControllerStatus.fault_flags``)."""

    ROBOT_MODE = 1 << 0
    SAFETY_MODE = 1 << 1
    PROGRAM_NOT_RUNNING = 1 << 2
    HEARTBEAT_LOST = 1 << 3
    PROGRAM_FAULT = 1 << 4
    STATE_STALE = 1 << 5
    RTDE_WRITE = 1 << 6
    STOP_COMMAND = 1 << 7
    RESET_TIMEOUT = 1 << 8
    STARTUP = 1 << 9
    POSE_LIMIT = 1 << 10
    HOME_UNSAFE = 1 << 11
    NON_FINITE_COMMAND = 1 << 12


#: Every bit set, by its Rust name.
FLAGS = (LimitFlags, StatusFlags, FaultFlags)


_TABLES = {}


def names(flags: enum.IntFlag) -> list[str]:
    """The names of the bits set, in bit order (unknown bits as ``bit<N>``)."""
    cls = type(flags)
    table = _TABLES.get(cls)
    if table is None:
        table = _TABLES[cls] = [(1 << n, _name(cls, n)) for n in range(32)]
    v = int(flags)
    return [name for bit, name in table if v & bit]


def _name(cls, n: int) -> str:
    try:
        return cls(1 << n).name or f"bit{n}"
    except ValueError:
        return f"bit{n}"
