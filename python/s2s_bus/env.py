"""``S2SEnv``: a Gymnasium environment whose far side is the s2s controller.

Spaces come from the limits the controller publishes (ControllerStatus);
``terminated``/``truncated`` come from the controller's Observation; ``info``
carries the tick's StepRecord (limit flags, proposed vs executed action).
The controller filters whatever is sent; this class refuses bad input
before sending, with an exception that names what was wrong.
"""

import math
import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from .errors import (
    CameraError,
    ActionDtypeError,
    CommandRefusedError,
    ControllerFaultError,
    ControllerTimeoutError,
    EpisodeOverError,
    InvalidActionError,
    StaleObservationError,
)
from .flags import FaultFlags, LimitFlags, StatusFlags, names
from .msg import Action, CommandKind, CommandRefusal, ControllerState, enum_variant_name
from .services import DEFAULT_NAMESPACE, Bus, frame_view, open_camera

_READY = (ControllerState.Hold, ControllerState.Servo)
_FAULTED = (ControllerState.Fault, ControllerState.Stopped)
_ACTION_NAMES = ("dx", "dy", "dz", "gripper")


def _state_name(v: int) -> str:
    try:
        return ControllerState(v).name
    except ValueError:
        return f"unknown({v})"


def _refusal(v: int) -> str:
    try:
        return enum_variant_name(CommandRefusal(v))
    except ValueError:
        return f"unknown({v})"


class S2SEnv(gym.Env):
    """The controller of namespace ``namespace`` as a Gymnasium environment.

    - action: ``[dx, dy, dz, gripper]`` float64 in metres: the TCP target's
      step (within ``±step_max_axis``; the controller also clamps its norm to
      ``step_max_norm``, see ``info["limit_flags"]``) and the absolute gripper
      opening target (``[gripper_min, gripper_max]``).
    - observation: a dict of float64 arrays — ``tcp_pose`` (measured x y z
      rx ry rz), ``gripper_opening`` (1), ``target_xyz`` (the target last
      commanded, inside the box above ``z_min``) and ``last_action`` (Δxyz + gripper the controller executed
      on the previous tick).
    - ``terminated``: the task succeeded (``Observation.terminal``).
      ``truncated``: the controller's step limit (``Observation.truncated``)
      or a fault (``info["fault"]``); either ends the episode.
    - ``reset()`` sends ResetEpisode, waits for its CommandResult and for the
      new episode's first observation. A fault is cleared first only when the
      controller's config allows learners to (``allow_learner_clear``) and
      the fault does not need the operator; otherwise reset raises
      ControllerFaultError naming the faults. ``reset(options={"take_over":
      True})`` joins the running episode instead (no reset, no motion): the
      way a restarted learner continues where a dead one stopped.
    - ``step(action, obs_seq=None)``: ``obs_seq`` (optional) must be the
      latest observation's seq; the action always answers that one.
    - ``cameras=("wrist",)``: each observation also carries each camera's
      frame (``uint8`` array, height × width × 3, one copy out of shared
      memory), paired by robot time: the frame whose ``robot_time`` equals the
      observation's (the simulator in lockstep renders exactly that state;
      waited for up to ``frame_wait_s``), else — once a camera has shown it
      does not render observation states, and from then on — the newest
      frame captured at or before the observation (waited for ≤ 20 ms). ``info["frame_age_s"]`` says how old each frame was
      (observation robot time − capture robot time). A frame missing or
      older than ``max_frame_age_s`` ends the episode cleanly: ``step``
      returns ``truncated`` with ``info["camera_stale"]`` naming the cameras
      (the controller holds the arm once no action comes); ``reset`` raises
      CameraError naming them. The controller never reads the cameras.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        namespace: str = DEFAULT_NAMESPACE,
        *,
        timeout_s: float = 10.0,
        reset_timeout_s: float = 90.0,
        policy_version: int = 1,
        root: str | None = None,
        cameras: tuple | list = (),
        camera_size: int = 96,
        frame_wait_s: float = 1.0,
        max_frame_age_s: float = 0.2,
    ):
        super().__init__()
        self.namespace = namespace
        self.timeout_s = float(timeout_s)
        self.reset_timeout_s = float(reset_timeout_s)
        self.policy_version = int(policy_version)
        self.bus = Bus(namespace, root=root)
        self.spec = EnvSpec(
            id="s2s/S2SEnv-v0",
            entry_point="s2s_bus.env:S2SEnv",
            nondeterministic=True,  # a real controller and robot (or simulator)
            kwargs={"namespace": namespace, "timeout_s": timeout_s, "reset_timeout_s": reset_timeout_s, "root": root},
            disable_env_checker=True,
        )
        self.status = self._wait_status()
        s = self.status
        self.step_max_axis = np.array(s.step_max_axis, dtype=np.float64)
        self.gripper_range = (float(s.gripper_min), float(s.gripper_max))
        self.action_space = spaces.Box(
            low=np.array([*(-self.step_max_axis), s.gripper_min]),
            high=np.array([*self.step_max_axis, s.gripper_max]),
            dtype=np.float64,
        )
        lo = np.array(s.box_min, dtype=np.float64)
        hi = np.array(s.box_max, dtype=np.float64)
        lo[2] = max(lo[2], s.z_min)
        m = s.watch_margin  # beyond it the controller faults (POSE_LIMIT)
        self.observation_space = spaces.Dict(
            {
                "tcp_pose": spaces.Box(
                    # rotation vector: UR reports its norm ≤ π; ±2π leaves room for rounding
                    low=np.array([*(lo - m), *([-2 * math.pi] * 3)]),
                    high=np.array([*(hi + m), *([2 * math.pi] * 3)]),
                    dtype=np.float64,
                ),
                "gripper_opening": spaces.Box(low=s.gripper_min - m, high=s.gripper_max + m, shape=(1,), dtype=np.float64),
                "target_xyz": spaces.Box(low=lo, high=hi, dtype=np.float64),
                "last_action": spaces.Box(low=self.action_space.low, high=self.action_space.high, dtype=np.float64),
            }
        )
        self.cameras = tuple(cameras)
        self.frame_wait_s = float(frame_wait_s)
        self.max_frame_age_s = float(max_frame_age_s)
        self._cam_subs = {
            c: open_camera(self.bus.node, namespace, c).subscriber_builder().create() for c in self.cameras
        }
        self._frames = {c: [] for c in self.cameras}  # camera → [(robot_time, header, pixels)], newest last
        self._first_header = {}
        self._exact = {}  # camera → still pairing exactly by robot time
        for c in self.cameras:
            self.observation_space.spaces[c] = spaces.Box(
                low=0, high=255, shape=(camera_size, camera_size, 3), dtype=np.uint8
            )
        self._camera_size = int(camera_size)
        self._obs = None  # the latest Observation (ctypes)
        self._over = True  # the episode ended: step() needs reset()
        self._records = {}  # obs_seq → StepRecord
        self._paired = {}  # obs_seq → {camera: frame} of the latest observation

    # -- helpers -----------------------------------------------------------------
    def _wait_status(self):
        until = time.monotonic() + self.timeout_s
        while True:
            st = self.bus.latest_status()
            if st is not None:
                return st
            if time.monotonic() > until:
                raise ControllerTimeoutError(
                    f"no ControllerStatus on {self.namespace}/status within {self.timeout_s} s: "
                    f"is s2s-controller running with --namespace {self.namespace}?"
                )
            time.sleep(0.01)

    def _poll_status(self):
        st = self.bus.latest_status()
        if st is not None:
            self.status = st
        return self.status

    def _next_obs(self, after_seq: int, timeout_s: float):
        until = time.monotonic() + timeout_s
        while True:
            o = self.bus.latest_observation(after_seq)
            if o is not None:
                return o
            if time.monotonic() > until:
                st = self._poll_status()
                raise ControllerTimeoutError(
                    f"no observation after seq {after_seq} on {self.namespace}/observation within {timeout_s} s "
                    f"(controller state {_state_name(st.state)}): is s2s-controller running?"
                )
            self.bus.wait_observation(0.02)

    def _command(self, kind: CommandKind, timeout_s: float):
        """Sends a command and waits for its CommandResult; raises CommandRefusedError if refused."""
        self.bus.command_results()  # drop answers to earlier commands
        seq = self.bus.send_command(kind)
        until = time.monotonic() + timeout_s
        while True:
            for r in self.bus.command_results():
                if r.seq == seq:
                    if not r.accepted:
                        raise CommandRefusedError(
                            f"the controller refused {kind.name}: {_refusal(r.reason)} "
                            f"(state {_state_name(r.state)})"
                        )
                    return r
            if time.monotonic() > until:
                raise ControllerTimeoutError(
                    f"no CommandResult for {kind.name} (seq {seq}) within {timeout_s} s"
                )
            time.sleep(0.002)

    def _fault_text(self, st) -> str:
        return ", ".join(names(FaultFlags(st.fault_flags))) or "none"

    def _wait_started(self):
        """Waits while the controller is starting up or recovering (it refuses resets then)."""
        until = time.monotonic() + self.reset_timeout_s
        while (st := self._poll_status()).state in (ControllerState.Starting, ControllerState.Recovering):
            if time.monotonic() > until:
                raise ControllerTimeoutError(
                    f"the controller is still {_state_name(st.state)} after {self.reset_timeout_s} s"
                )
            time.sleep(0.01)

    def _clear_fault_if_allowed(self):
        self._wait_started()
        st = self._poll_status()
        if st.state not in _FAULTED:
            return
        faults = self._fault_text(st)
        if st.status_flags & StatusFlags.OPERATOR_REQUIRED:
            raise ControllerFaultError(
                f"controller in {_state_name(st.state)} with faults {faults}, which only the operator may clear: "
                f"`s2s-controller ctl clear-fault`"
            )
        if not st.allow_learner_clear:
            raise ControllerFaultError(
                f"controller in {_state_name(st.state)} with faults {faults}; the config does not allow learners "
                f"to clear faults (allow_learner_clear = false): `s2s-controller ctl clear-fault`"
            )
        self._command(CommandKind.ClearFault, self.timeout_s)
        until = time.monotonic() + self.reset_timeout_s
        while self._poll_status().state not in _READY:
            if time.monotonic() > until:
                raise ControllerTimeoutError(f"the fault ({faults}) did not clear within {self.reset_timeout_s} s")
            time.sleep(0.01)

    def _to_obs(self, o) -> dict:
        out = {
            "tcp_pose": np.array(o.tcp_pose, dtype=np.float64),
            "gripper_opening": np.array([o.gripper_opening], dtype=np.float64),
            "target_xyz": np.array(o.target_xyz, dtype=np.float64),
            "last_action": np.array(o.last_action, dtype=np.float64),
        }
        out.update(self._paired.get(o.seq, {}))
        return out

    def _take_frames(self, cam: str) -> None:
        """Copies every waiting frame of ``cam`` out of shared memory (checked)."""
        sub = self._cam_subs[cam]
        while (s := sub.receive()) is not None:
            try:
                h, px = frame_view(s)
                first = self._first_header.setdefault(cam, h)
                if (h.width, h.height, h.format) != (first.width, first.height, first.format):
                    raise CameraError(
                        f"camera {cam}: frame {h.seq} is {h.width}x{h.height} format {h.format}, "
                        f"its frames so far were {first.width}x{first.height} format {first.format}"
                    )
                if (h.height, h.width) != (self._camera_size, self._camera_size):
                    raise CameraError(
                        f"camera {cam}: frames are {h.width}x{h.height}, this environment expects camera_size "
                        f"{self._camera_size}"
                    )
                self._frames[cam].append((h.robot_time, h, np.array(px)))
                del px
            finally:
                s.delete()
        del self._frames[cam][:-8]  # the last few are enough to pair with

    def _pair(self, o) -> tuple:
        """Pairs observation ``o`` with each camera's frame: (frames, ages, stale cameras).

        A camera starts out "exact" (the simulator in lockstep renders the
        observation's own state: wait up to ``frame_wait_s`` for that
        frame); once a pairing found no exact frame it is "latest" (a real
        or free-running camera: the newest frame captured at or before the
        observation, waiting at most 20 ms for one, so the action still
        meets its deadline)."""
        frames, ages, stale = {}, {}, []
        t0 = time.monotonic()
        for cam in self.cameras:
            exact_mode = self._exact.get(cam, True)
            until = t0 + (self.frame_wait_s if exact_mode else min(self.frame_wait_s, 0.02))
            while True:
                self._take_frames(cam)
                exact = [f for f in self._frames[cam] if f[0] == o.robot_time_s]
                before = [f for f in self._frames[cam] if f[0] <= o.robot_time_s]
                pick = exact[-1] if exact else None
                if pick is None and not exact_mode and before:
                    pick = before[-1]
                if pick is not None or time.monotonic() > until:
                    if pick is None and before:
                        pick = before[-1]
                        self._exact[cam] = False
                    break
                time.sleep(0.0005)
            if pick is None:
                ages[cam] = None
                stale.append(cam)
                continue
            ages[cam] = float(o.robot_time_s - pick[0])
            frames[cam] = pick[2]
            if ages[cam] > self.max_frame_age_s:
                stale.append(cam)
        return frames, ages, stale

    def _attach_frames(self, o, info: dict) -> list:
        """Pairs ``o`` with its frames into the observation and ``info``; the stale cameras."""
        self._paired = {}
        if not self.cameras:
            return []
        frames, ages, stale = self._pair(o)
        self._paired = {o.seq: frames}
        info["frame_age_s"] = ages
        info["camera_stale"] = stale
        return stale

    def _faulted(self, o) -> bool:
        return o.state in _FAULTED or bool(o.status_flags & StatusFlags.FAULT)

    def _info(self, o, rec) -> dict:
        info = {
            "obs_seq": int(o.seq),
            "episode_id": int(o.episode_id),
            "episode_step": int(o.episode_step),
            "state": _state_name(o.state),
            "status_flags": names(StatusFlags(o.status_flags)),
            "terminal": bool(o.terminal),
            "controller_truncated": bool(o.truncated),
            "fault": self._faulted(o),
        }
        if info["fault"]:
            # The tick's status comes after its observation: wait for the one that shows the fault.
            until = time.monotonic() + 0.5
            while (st := self._poll_status()).state not in _FAULTED and time.monotonic() < until:
                time.sleep(0.001)
            info["fault_flags"] = names(FaultFlags(st.fault_flags))
        if rec is not None:
            info["step_record"] = rec.to_dict()
            info["limit_flags"] = names(LimitFlags(rec.limit_flags))
            info["proposed"] = np.array(rec.proposed, dtype=np.float64)
            info["executed"] = np.array(rec.executed, dtype=np.float64)
        return info

    def _record_for(self, obs_seq: int, wait_s: float):
        """The StepRecord of the tick that answered ``obs_seq`` (published just before the next observation)."""
        until = time.monotonic() + wait_s
        while True:
            for r in self.bus.step_records():
                self._records[r.obs_seq] = r
            if obs_seq in self._records:
                rec = self._records.pop(obs_seq)
                for k in [k for k in self._records if k < obs_seq]:
                    del self._records[k]
                return rec
            if time.monotonic() > until:
                return None
            time.sleep(0.0005)

    # -- the Gymnasium API -------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """Starts a new episode (ResetEpisode) or, with ``options={"take_over": True}``, joins the running one."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"take_over"}
        if unknown:
            raise ValueError(f"reset: unknown options {sorted(unknown)} (known: take_over)")
        self._records.clear()
        if options.get("take_over"):
            o = self._next_obs(0, self.timeout_s)
            if self._faulted(o):
                self._clear_fault_if_allowed()
                o = self._next_obs(o.seq, self.timeout_s)
        else:
            o = self._reset_episode()
        self.bus.step_records()  # records of earlier ticks are of no interest
        self._obs = o
        self._over = bool(o.terminal or o.truncated or self._faulted(o))
        info = self._info(o, None)
        stale = self._attach_frames(o, info)
        # Waiting for the first frames may outlast the observation's action
        # deadline (a free-running camera): start from the newest one.
        for _ in range(3):
            newer = self.bus.latest_observation(o.seq)
            if newer is None:
                break
            o = newer
            self._obs = o
            self._over = bool(o.terminal or o.truncated or self._faulted(o))
            info = self._info(o, None)
            stale = self._attach_frames(o, info)
        if stale:
            self._over = True
            ages = info["frame_age_s"]
            raise CameraError(
                "; ".join(
                    f"camera {c}: "
                    + (
                        f"no frame for observation {o.seq} (robot time {o.robot_time_s:.3f} s) within {self.frame_wait_s} s"
                        if ages[c] is None
                        else f"the newest frame is {ages[c]:.3f} s old (max_frame_age_s {self.max_frame_age_s})"
                    )
                    for c in stale
                )
                + " — is its producer running (s2s-hil-sim --cameras …)?"
            )
        return self._to_obs(o), info

    def _reset_episode(self):
        for attempt in range(3):
            self._clear_fault_if_allowed()
            before = self._poll_status().episode_id
            self._command(CommandKind.ResetEpisode, self.timeout_s)
            until = time.monotonic() + self.reset_timeout_s
            seq = 0
            while True:
                o = self._next_obs(seq, self.reset_timeout_s)
                seq = o.seq
                if o.episode_id > before and o.state in _READY and not o.status_flags & StatusFlags.RESETTING:
                    break
                if o.episode_id == before and o.state in _FAULTED and attempt < 2:
                    o = None  # faulted while homing: clear (if allowed) and reset again
                    break
                if o.state in _FAULTED and o.episode_id > before:
                    break
                if time.monotonic() > until:
                    raise ControllerTimeoutError(
                        f"episode reset did not finish within {self.reset_timeout_s} s "
                        f"(state {_state_name(o.state)}, episode {o.episode_id})"
                    )
            if o is None:
                continue
            # The controller may start the new episode on a snapshot from before
            # the scene reset with the old episode's latched success input
            # (see learner collect::start_episode): reset again.
            if o.terminal and o.episode_step == 0 and attempt < 2:
                continue
            return o
        raise ControllerFaultError(
            f"episode reset failed three times (state {_state_name(o.state) if o else 'fault'}, "
            f"faults {self._fault_text(self._poll_status())})"
        )

    def check_action(self, action) -> np.ndarray:
        """The action as a float64 array, or an exception naming what is wrong with it."""
        a = np.asarray(action)
        if a.dtype.kind != "f":
            raise ActionDtypeError(
                f"action dtype {a.dtype} is not a float: pass a float32/float64 array [dx, dy, dz, gripper] in metres"
            )
        if a.shape != (4,):
            raise InvalidActionError(f"action shape {a.shape}: want (4,) = [dx, dy, dz, gripper] in metres")
        a = a.astype(np.float64)
        lo, hi = self.action_space.low, self.action_space.high
        if np.isfinite(a).all() and (a >= lo).all() and (a <= hi).all():
            return a  # the fast path; the loops below name what is wrong
        for i, v in enumerate(a):
            if not math.isfinite(v):
                raise InvalidActionError(f"action[{i}] ({_ACTION_NAMES[i]}) is {float(v)}: actions must be finite")
        for i, v in enumerate(a):
            if v < lo[i] or v > hi[i]:
                raise InvalidActionError(
                    f"action[{i}] ({_ACTION_NAMES[i]}) = {float(v)} is outside [{float(lo[i])}, {float(hi[i])}] "
                    f"(the controller's {'step_max_axis' if i < 3 else 'gripper range'})"
                )
        return a

    def step(self, action, obs_seq: int | None = None):
        """Sends ``action`` answering the latest observation, waits for the next one."""
        t0 = time.perf_counter_ns()
        if self._obs is None or self._over:
            raise EpisodeOverError("the episode is over (or never started): call reset() first")
        a = self.check_action(action)
        cur = self._obs
        if obs_seq is not None and int(obs_seq) != cur.seq:
            raise StaleObservationError(
                f"obs_seq {obs_seq} is not the latest observation ({cur.seq}): actions answer the latest observation"
            )
        newer = self.bus.latest_observation(cur.seq)
        if newer is not None:
            # The controller has moved on (the policy missed the action deadline):
            # an action for the old observation would be stale; it holds the arm.
            self._obs = newer
            self._over = bool(newer.terminal or newer.truncated or self._faulted(newer))
            raise StaleObservationError(
                f"observation {cur.seq} is stale: the controller has published {newer.seq} since "
                f"(the action came after its deadline); nothing was sent — act on the latest observation "
                f"(env.last_observation) and step again"
            )
        self.bus.send_action(
            Action(obs_seq=cur.seq, policy_version=self.policy_version, delta_xyz=(*a[:3],), gripper=a[3])
        )
        t_sent = time.perf_counter_ns()
        o = self._next_obs(cur.seq, self.timeout_s)
        t_obs = time.perf_counter_ns()
        rec = self._record_for(cur.seq, 0.5)
        self._obs = o
        fault = self._faulted(o)
        terminated = bool(o.terminal)
        truncated = bool(o.truncated) or (fault and not terminated)
        self._over = terminated or truncated
        info = self._info(o, rec)
        if self._attach_frames(o, info) and not self._over:
            # No usable frame for this observation: the episode ends here,
            # cleanly (no action answers it; the controller holds the arm).
            truncated = True
            self._over = True
        t_end = time.perf_counter_ns()
        info["overhead_ns"] = (t_sent - t0) + (t_end - t_obs)
        return self._to_obs(o), float(o.reward), terminated, truncated, info

    @property
    def last_observation(self) -> dict:
        """The latest observation (as ``step`` returns it)."""
        return self._to_obs(self._obs)

    @property
    def last_raw_observation(self):
        """The latest Observation message (ctypes), or None before reset()."""
        return self._obs

    def close(self):
        """Releases the bus ports (idempotent). The controller holds the arm once no actions come."""
        bus = self.__dict__.get("bus")
        if bus is not None:
            bus.close()
        super().close()
