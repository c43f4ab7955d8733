"""The services of one namespace, opened with the Rust side's QoS.

``shm/src/services.rs`` is the reference: the same service names
(``<ns>/observation`` …), the same payload types, and the same QoS numbers
below (a peer that opens a service with other QoS gets iceoryx2's
incompatible-QoS error). ``Bus`` opens the ports a learner needs.
"""

import ctypes
import os
import re

import iceoryx2 as iox2

from .msg import Action, Command, CommandResult, ControllerStatus, FrameHeader, Observation, StepRecord

#: Namespace used when none is given (``s2s_shm::services::DEFAULT_NAMESPACE``).
DEFAULT_NAMESPACE = "s2s"
#: Subscriber buffers and history (``s2s_shm::services::*_MAX_BUFFER``, ``COMMAND_RESULT_HISTORY``).
OBSERVATION_MAX_BUFFER = 4
ACTION_MAX_BUFFER = 8
STEP_MAX_BUFFER = 256
COMMAND_MAX_BUFFER = 16
COMMAND_RESULT_HISTORY = 16
#: History and subscriber buffer of a camera service (``s2s_shm::services::CAMERA_MAX_BUFFER``).
CAMERA_MAX_BUFFER = 2
#: ``max_nodes`` of every service.
MAX_NODES = 16

#: pub-sub services: topic → (payload, history, subscriber max buffer, max publishers, max subscribers)
PUBSUB_QOS = {
    "observation": (Observation, 1, OBSERVATION_MAX_BUFFER, 1, 8),
    "action": (Action, 0, ACTION_MAX_BUFFER, 4, 4),
    "step": (StepRecord, 0, STEP_MAX_BUFFER, 1, 8),
    "status": (ControllerStatus, 1, 1, 1, 8),
    "command": (Command, 0, COMMAND_MAX_BUFFER, 8, 2),
    "command_result": (CommandResult, COMMAND_RESULT_HISTORY, COMMAND_RESULT_HISTORY, 1, 8),
}
#: event services: topic → (max notifiers, max listeners)
EVENT_QOS = {
    "observation": (2, 8),
    "action": (8, 2),
}

_NS = re.compile(r"^[A-Za-z0-9._/-]+$")


def validate_namespace(ns: str) -> None:
    """Raises ValueError unless ``ns`` is a valid namespace (as ``s2s_shm::services::validate_namespace``)."""
    if not isinstance(ns, str) or not ns:
        raise ValueError(f"namespace {ns!r}: must be a non-empty string")
    if ns.startswith("/") or ns.endswith("/"):
        raise ValueError(f"namespace {ns!r}: must not start or end with '/'")
    if not _NS.match(ns):
        bad = next(c for c in ns if not (c.isascii() and (c.isalnum() or c in "-_./")))
        raise ValueError(f"namespace {ns!r}: contains {bad!r}; use ASCII letters, digits, - _ . /")
    if len(ns) > 200:
        raise ValueError(f"namespace {ns!r}: longer than 200 characters")


def service_name(ns: str, topic: str) -> str:
    """``<ns>/<topic>``."""
    return f"{ns}/{topic}"


def config(root: str | None = None):
    """An explicit iceoryx2 config: the defaults (as ``s2s_shm::services::config(None)``).

    ``root`` (a folder) moves iceoryx2's files under it, as the Rust
    ``config(Some(root))``; both sides must use the same root.
    """
    c = iox2.config.default()
    if root is not None:
        r = root if root.endswith("/") else root + "/"
        c.global_cfg.root_path = iox2.Path.new(r)
    return c


def open_pubsub(node, ns: str, topic: str):
    """Opens (or creates) the pub-sub service ``<ns>/<topic>`` with its QoS."""
    payload, history, max_buffer, max_pub, max_sub = PUBSUB_QOS[topic]
    return (
        node.service_builder(iox2.ServiceName.new(service_name(ns, topic)))
        .publish_subscribe(payload)
        .enable_safe_overflow(True)
        .history_size(history)
        .subscriber_max_buffer_size(max_buffer)
        .max_publishers(max_pub)
        .max_subscribers(max_sub)
        .max_nodes(MAX_NODES)
        .open_or_create()
    )


def open_event(node, ns: str, topic: str):
    """Opens (or creates) the event service ``<ns>/<topic>`` with its QoS."""
    max_notifiers, max_listeners = EVENT_QOS[topic]
    return (
        node.service_builder(iox2.ServiceName.new(service_name(ns, topic)))
        .event()
        .max_notifiers(max_notifiers)
        .max_listeners(max_listeners)
        .max_nodes(MAX_NODES)
        .open_or_create()
    )


def open_camera(node, ns: str, camera: str):
    """Opens (or creates) ``<ns>/camera/<camera>``: the pixels as a ``u8``
    slice, ``FrameHeader`` as the user header (as ``s2s_shm::services::camera``)."""
    if not re.fullmatch(r"[a-z0-9_-]{1,31}", camera):
        raise ValueError(f"camera name {camera!r}: use 1 to 31 of a-z, 0-9, - and _")
    return (
        node.service_builder(iox2.ServiceName.new(f"{ns}/camera/{camera}"))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(FrameHeader)
        .enable_safe_overflow(True)
        .history_size(CAMERA_MAX_BUFFER)
        .subscriber_max_buffer_size(CAMERA_MAX_BUFFER)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(MAX_NODES)
        .open_or_create()
    )


def frame_view(sample):
    """``(header, pixels)`` of a received camera sample, checked: ``header`` a
    copy of its ``FrameHeader``, ``pixels`` a read-only numpy ``uint8`` array of
    shape (height, width, channels) viewing the shared memory in place (no
    copy; valid until the sample is deleted). Raises ``FrameError`` naming the
    camera when the header disagrees with the payload."""
    import numpy as np

    header = FrameHeader()
    ctypes.memmove(ctypes.byref(header), sample.user_header(), ctypes.sizeof(FrameHeader))
    payload = sample.payload()
    fmt = header.check(payload.number_of_elements)
    buf = (ctypes.c_uint8 * payload.number_of_elements).from_address(payload.data_ptr)
    flat = np.frombuffer(buf, dtype=np.uint8)
    flat.flags.writeable = False
    channels = 3 if int(fmt) == 1 else 1
    rows = flat.reshape(header.height, header.stride)[:, : header.width * channels]
    return header, rows.reshape(header.height, header.width, channels)


def _copy(sample, cls):
    out = cls()
    ctypes.memmove(ctypes.byref(out), sample.payload_ptr, ctypes.sizeof(cls))
    sample.delete()
    return out


class Bus:
    """The learner's ports on namespace ``ns``: observations (+ their event),
    actions (+ their event), step records, status, commands and their results.

    Received messages are copied out of shared memory (plain ctypes values).
    """

    def __init__(self, namespace: str = DEFAULT_NAMESPACE, root: str | None = None):
        validate_namespace(namespace)
        self.namespace = namespace
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        self.node = iox2.NodeBuilder.new().config(config(root)).create(iox2.ServiceType.Ipc)
        n, ns = self.node, namespace
        self._obs = open_pubsub(n, ns, "observation").subscriber_builder().buffer_size(1).create()
        self._obs_listener = open_event(n, ns, "observation").listener_builder().create()
        self._act = open_pubsub(n, ns, "action").publisher_builder().create()
        self._act_notifier = open_event(n, ns, "action").notifier_builder().create()
        self._steps = open_pubsub(n, ns, "step").subscriber_builder().buffer_size(STEP_MAX_BUFFER).create()
        self._status = open_pubsub(n, ns, "status").subscriber_builder().create()
        self._cmd = open_pubsub(n, ns, "command").publisher_builder().create()
        self._results = (
            open_pubsub(n, ns, "command_result").subscriber_builder().buffer_size(COMMAND_RESULT_HISTORY).create()
        )
        # Unique per sender, as CommandResult.seq asks: pid << 32 | counter.
        self._cmd_seq = (os.getpid() & 0xFFFFFFFF) << 32

    # -- receiving -----------------------------------------------------------
    def latest_observation(self, after_seq: int = 0):
        """The newest Observation with ``seq > after_seq`` waiting, or None."""
        latest = None
        while (s := self._obs.receive()) is not None:
            o = _copy(s, Observation)
            if o.seq > after_seq:
                latest = o
        return latest

    def wait_observation(self, timeout_s: float = 0.02) -> None:
        """Blocks until the controller notifies an observation (or the timeout)."""
        self._obs_listener.timed_wait(iox2.Duration.from_secs_f64(timeout_s))

    def step_records(self) -> list:
        """Every StepRecord received since the last call, oldest first."""
        out = []
        while (s := self._steps.receive()) is not None:
            out.append(_copy(s, StepRecord))
        return out

    def latest_status(self):
        """The newest ControllerStatus waiting (history 1: also the last one published before we subscribed), or None."""
        latest = None
        while (s := self._status.receive()) is not None:
            latest = _copy(s, ControllerStatus)
        return latest

    def command_results(self) -> list:
        """Every CommandResult received since the last call."""
        out = []
        while (s := self._results.receive()) is not None:
            out.append(_copy(s, CommandResult))
        return out

    # -- sending -------------------------------------------------------------
    def send_action(self, action: Action) -> None:
        """Publishes ``action`` and notifies ``<ns>/action``."""
        self._act.send_copy(action)
        self._act_notifier.notify()

    def send_command(self, kind: int) -> int:
        """Sends a learner Command of ``kind``; returns its seq (match the CommandResult on it)."""
        self._cmd_seq += 1
        self._cmd.send_copy(Command(seq=self._cmd_seq, kind=int(kind), source=2))
        return self._cmd_seq

    def close(self) -> None:
        """Releases the ports and the node (idempotent)."""
        for name in ("_obs", "_obs_listener", "_act", "_act_notifier", "_steps", "_status", "_cmd", "_results"):
            port = self.__dict__.pop(name, None)
            if port is not None:
                port.delete()
        node = self.__dict__.pop("node", None)
        if node is not None:
            del node
