"""The exceptions of s2s_bus. Every one names what was wrong."""


class S2SError(Exception):
    """Base of every s2s_bus error."""


class ActionDtypeError(S2SError, TypeError):
    """The action is not an array of floats (e.g. ints, bools, objects)."""


class InvalidActionError(S2SError, ValueError):
    """The action has the wrong shape, a NaN/inf, or a value outside the action space."""


class StaleObservationError(S2SError, ValueError):
    """The action answers an observation that is not the controller's latest."""


class EpisodeOverError(S2SError, RuntimeError):
    """step() after the episode ended (terminal, truncated or fault): call reset()."""


class ControllerFaultError(S2SError, RuntimeError):
    """The controller is in fault and the learner may not (or could not) clear it."""


class CommandRefusedError(S2SError, RuntimeError):
    """The controller refused a command (its CommandResult says why)."""


class ControllerTimeoutError(S2SError, TimeoutError):
    """The controller did not answer in time (is it running under this namespace?)."""


class FrameError(S2SError, ValueError):
    """A camera frame whose header disagrees with its payload (size, format,
    geometry): the message names the camera and the frame."""


class CameraError(S2SError, RuntimeError):
    """A camera the environment pairs observations with sent no frame for an
    observation (stopped, never started, or too late): names the camera."""
