"""s2s_bus: Python on the s2s shared-memory bus.

- ``s2s_bus.msg``: the messages as ctypes structures (exact Rust names and
  iceoryx2 type names) and ``SCHEMA``, the versions this package speaks.
- ``s2s_bus.flags``: the bit sets (LimitFlags, StatusFlags, FaultFlags).
- ``s2s_bus.services``: the services of a namespace with the Rust side's QoS; ``Bus``.
- ``s2s_bus.env``: ``S2SEnv``, a Gymnasium environment over a running controller.
- ``s2s_bus.layout``: the layout description the drift test compares with Rust's.

Example::

    import numpy as np, s2s_bus
    env = s2s_bus.S2SEnv(namespace="s2s")
    obs, info = env.reset()
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, -0.005, 0.02]))
"""

from . import errors, flags, msg, services
from .errors import *  # noqa: F401,F403
from .flags import FaultFlags, LimitFlags, StatusFlags
from .msg import (
    SCHEMA,
    SCHEMA_VERSION,
    Action,
    Command,
    CommandKind,
    CommandRefusal,
    CommandResult,
    CommandSource,
    ControllerState,
    ControllerStatus,
    Observation,
    PendingRequest,
    StepMode,
    StepRecord,
)
from .services import Bus


def __getattr__(name):
    # Imported lazily so that the message types work without gymnasium.
    if name == "S2SEnv":
        from .env import S2SEnv

        return S2SEnv
    raise AttributeError(name)
