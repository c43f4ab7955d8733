"""The message types of the s2s shared-memory bus, as ctypes structures.

One class per Rust type of ``s2s_shm::msg`` (``shm/src/msg.rs``), with the
same name, the same fields in the same order and the same iceoryx2 type
name (``type_name()``), so the Python iceoryx2 package maps each onto the
Rust service. ``shm/LAYOUT.md`` documents every byte; the layout test
(``tests/tests/python_bus.rs``) compares these classes field by field with
what the Rust side reports (``s2s-shm-layout``) and fails on any drift.

``SCHEMA`` is the one place that says which versions this package speaks.
"""

import ctypes
import enum

#: Version of each message's schema; part of its iceoryx2 type name
#: ``s2s::<Name>/v<N>``. The Rust side (shm/src/msg.rs) must say the same.
SCHEMA = {
    "Observation": 1,
    "Action": 1,
    "StepRecord": 1,
    "ControllerStatus": 4,
    "Command": 1,
    "CommandResult": 1,
    "FrameHeader": 1,
}

#: ``s2s_shm::SCHEMA_VERSION``: the schema's base version.
SCHEMA_VERSION = 1

u8 = ctypes.c_uint8
u32 = ctypes.c_uint32
u64 = ctypes.c_uint64
f64 = ctypes.c_double


def _type_name(cls):
    return f"s2s::{cls.__name__}/v{SCHEMA[cls.__name__]}"


class _Message(ctypes.Structure):
    """Base of every message: iceoryx2 type name, value-style repr."""

    @classmethod
    def type_name(cls) -> str:
        """The iceoryx2 type name, ``s2s::<Name>/v<N>`` (see ``SCHEMA``)."""
        return _type_name(cls)

    def to_dict(self) -> dict:
        """The fields as plain Python values (arrays as lists)."""
        out = {}
        for name, _t in self._fields_:
            v = getattr(self, name)
            out[name] = list(v) if isinstance(v, ctypes.Array) else v
        return out

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "_pad")
        return f"{type(self).__name__}({fields})"


class Observation(_Message):
    """One observation per controller tick (``<ns>/observation``)."""

    _fields_ = [
        ("seq", u64),
        ("tick", u64),
        ("robot_time_s", f64),
        ("mono_ns", u64),
        ("episode_id", u64),
        ("episode_step", u32),
        ("status_flags", u32),
        ("tcp_pose", f64 * 6),
        ("tcp_speed", f64 * 6),
        ("tcp_force", f64 * 6),
        ("q", f64 * 6),
        ("qd", f64 * 6),
        ("target_xyz", f64 * 3),
        ("gripper_opening", f64),
        ("reward", f64),
        ("last_action", f64 * 4),
        ("terminal", u8),
        ("truncated", u8),
        ("state", u8),
        ("_pad", u8 * 5),
    ]


class Action(_Message):
    """The learner's answer to one Observation (``<ns>/action``)."""

    _fields_ = [
        ("obs_seq", u64),
        ("policy_version", u64),
        ("delta_xyz", f64 * 3),
        ("gripper", f64),
    ]


class StepRecord(_Message):
    """One record per tick: proposed vs executed and why (``<ns>/step``)."""

    _fields_ = [
        ("tick", u64),
        ("obs_seq", u64),
        ("action_obs_seq", u64),
        ("policy_version", u64),
        ("episode_id", u64),
        ("episode_step", u32),
        ("limit_flags", u32),
        ("proposed", f64 * 4),
        ("executed", f64 * 4),
        ("target_xyz", f64 * 3),
        ("measured_xyz", f64 * 3),
        ("deadline_ns", u64),
        ("wake_late_ns", u64),
        ("action_wait_ns", u64),
        ("cycle_ns", u64),
        ("skipped_periods", u32),
        ("state", u8),
        ("_pad", u8 * 3),
    ]


class ControllerStatus(_Message):
    """State, limits and rate in force, counters (``<ns>/status``, history 1)."""

    _fields_ = [
        ("mono_ns", u64),
        ("ticks", u64),
        ("missed_periods", u64),
        ("holds", u64),
        ("faults", u64),
        ("stale_actions", u64),
        ("episode_id", u64),
        ("episode_step", u32),
        ("max_episode_steps", u32),
        ("state", u32),
        ("fault_flags", u32),
        ("step_mode", u32),
        ("allow_learner_clear", u32),
        ("rate_hz", f64),
        ("action_deadline_s", f64),
        ("step_max_axis", f64 * 3),
        ("step_max_norm", f64),
        ("box_min", f64 * 3),
        ("box_max", f64 * 3),
        ("z_min", f64),
        ("gripper_min", f64),
        ("gripper_max", f64),
        ("gripper_step_max", f64),
        ("tcp_length", f64),
        ("home_q", f64 * 6),
        ("late_p99_ns", u64),
        ("late_max_ns", u64),
        ("commands_accepted", u64),
        ("commands_refused", u64),
        ("status_flags", u32),
        ("pending_request", u32),
        ("reach_min_radius", f64),
        ("reach_max", f64),
        ("watch_margin", f64),
        ("home_xyz", f64 * 3),
        ("force_limit", f64),
    ]


class Command(_Message):
    """A command to the controller (``<ns>/command``; ``source`` must be 2)."""

    _fields_ = [
        ("seq", u64),
        ("kind", u32),
        ("source", u32),
    ]


class CommandResult(_Message):
    """The controller's answer to one Command (``<ns>/command_result``)."""

    _fields_ = [
        ("seq", u64),
        ("tick", u64),
        ("kind", u32),
        ("source", u32),
        ("accepted", u32),
        ("reason", u32),
        ("state", u32),
        ("_pad", u32),
    ]


class FrameHeader(_Message):
    """``s2s_shm::FrameHeader``: the user header of a camera frame on
    ``<ns>/camera/<name>``; the pixels are the sample's ``[u8]`` payload
    (``stride * height`` bytes, ``format`` a ``PixelFormat``)."""

    _fields_ = [
        ("seq", u64),
        ("mono_ns", u64),
        ("robot_time", f64),
        ("tick", u64),
        ("width", u32),
        ("height", u32),
        ("stride", u32),
        ("format", u32),
        ("camera_id", u32),
        ("_pad", u32),
        ("camera", u8 * 32),
    ]

    def camera_name(self) -> str:
        """The camera name (up to the first NUL)."""
        return bytes(self.camera).split(b"\0", 1)[0].decode("utf-8", "replace")

    def check(self, payload_len: int) -> "PixelFormat":
        """The pixel format, or ``FrameError`` naming the camera when the
        header disagrees with a payload of ``payload_len`` bytes (as
        ``FrameHeader::check`` in Rust)."""
        from .errors import FrameError

        name = self.camera_name()
        try:
            fmt = PixelFormat(self.format)
        except ValueError:
            raise FrameError(f"camera {name}: frame {self.seq} has unknown pixel format {self.format}") from None
        row = self.width * (3 if fmt == PixelFormat.Rgb8 else 1)
        if not (0 < self.width <= 4096 and 0 < self.height <= 4096) or self.stride < row:
            raise FrameError(
                f"camera {name}: frame {self.seq} has a bad geometry: {self.width}x{self.height}, stride {self.stride}"
            )
        if self.stride * self.height != payload_len:
            raise FrameError(
                f"camera {name}: frame {self.seq} says {self.stride * self.height} B, its payload has {payload_len} B"
            )
        return fmt


#: Every message class, in the order of shm/src/msg.rs (then frame.rs).
MESSAGES = (Observation, Action, StepRecord, ControllerStatus, Command, CommandResult, FrameHeader)


class ControllerState(enum.IntEnum):
    """``s2s_shm::ControllerState`` (u8 in Observation/StepRecord, u32 elsewhere)."""

    Starting = 0
    Hold = 1
    Servo = 2
    Homing = 3
    SceneReset = 4
    Fault = 5
    Stopped = 6
    Recovering = 7


class CommandKind(enum.IntEnum):
    """``s2s_shm::CommandKind``."""

    ResetEpisode = 1
    ClearFault = 2
    Stop = 3
    Home = 4


class CommandSource(enum.IntEnum):
    """``s2s_shm::CommandSource``: on ``<ns>/command`` only Learner is accepted."""

    Operator = 1
    Learner = 2


class StepMode(enum.IntEnum):
    """``s2s_shm::StepMode``."""

    Clamp = 0
    Reject = 1


class PendingRequest(enum.IntEnum):
    """``s2s_shm::PendingRequest``."""

    None_ = 0
    UnlockProtectiveStop = 1
    UploadProgram = 2
    SceneReset = 3


class CommandRefusal(enum.IntEnum):
    """``s2s_shm::CommandRefusal`` (``CommandResult.reason``)."""

    None_ = 0
    UnknownKind = 1
    UnknownSource = 2
    OperatorChannelOnly = 3
    LearnerClearNotAllowed = 4
    OperatorRequired = 5
    NotInFault = 6
    NotAllowedInState = 7
    RobotNotRecoverable = 8
    StateStale = 9
    QueueFull = 10
    NotOperator = 11


class PixelFormat(enum.IntEnum):
    """``s2s_shm::PixelFormat`` (``FrameHeader.format``)."""

    Rgb8 = 1
    Gray8 = 2


#: Every enum, by its Rust name.
ENUMS = (ControllerState, CommandKind, CommandSource, StepMode, PendingRequest, CommandRefusal, PixelFormat)


def enum_variant_name(member: enum.IntEnum) -> str:
    """The Rust variant name (``None_`` is Rust's ``None``)."""
    return "None" if member.name == "None_" else member.name
