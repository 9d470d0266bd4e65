"""Every message Lookout sends, declared once.

Each message is a dataclass whose fields say what the codec checks on decode:

- ``scalar(type)``: an int, float, str or bool (``optional=True`` allows None; ``low``/``high``
  bound numbers);
- ``array(dtype, shape)``: a numpy array of exactly that dtype. Shape entries are ints (fixed) or
  names (symbolic dims): one name has one size across the message, and a receiver can pin it
  (``decode(..., dims={"C": 3})``). ``finite`` rejects NaN/inf, ``low``/``high`` bound values;
- ``array_map(dtype)``: a str -> array mapping (network weights).

Field names follow TorchRL (``observation``, ``action``, ``("next", "reward")`` ...);
:data:`TRANSITION_TD_KEYS` maps the flat wire names onto TensorDict keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

SCHEMA_VERSION = 2  # 2: robot commands carry their sender's incarnation
INT63 = 2**63 - 1  # the largest id or counter a receiver needs to handle


@dataclass(frozen=True)
class ScalarSpec:
    type: type
    optional: bool = False
    low: float | None = None
    high: float | None = None


@dataclass(frozen=True)
class ArraySpec:
    dtype: str
    shape: tuple[int | str, ...]
    finite: bool = True
    low: float | None = None
    high: float | None = None
    optional: bool = False
    below: str | None = None  # values must be < dims[below] when the receiver pins that dim


@dataclass(frozen=True)
class ArrayMapSpec:
    dtype: str
    finite: bool = True
    max_ndim: int = 6


def scalar(
    typ: type,
    doc: str,
    optional: bool = False,
    default: Any = dataclasses.MISSING,
    *,
    low: float | None = None,
    high: float | None = None,
) -> Any:
    if optional and default is dataclasses.MISSING:
        default = None
    return field(default=default, metadata={"spec": ScalarSpec(typ, optional, low, high), "doc": doc})


def array(
    dtype: str,
    shape: tuple[int | str, ...],
    doc: str,
    *,
    finite: bool = True,
    low: float | None = None,
    high: float | None = None,
    optional: bool = False,
    below: str | None = None,
) -> Any:
    kw: dict[str, Any] = {"default": None} if optional else {}
    spec = ArraySpec(dtype, shape, finite, low, high, optional, below)
    return field(metadata={"spec": spec, "doc": doc}, **kw)


def array_map(dtype: str, doc: str) -> Any:
    return field(metadata={"spec": ArrayMapSpec(dtype), "doc": doc})


class Message:
    """Base of every message: ``KIND`` names it on the wire."""

    KIND: ClassVar[str]


REGISTRY: dict[str, type[Message]] = {}


M = TypeVar("M", bound=type[Message])


def message(cls: M) -> M:
    """Class decorator: a keyword-only dataclass registered under its KIND."""
    cls = dataclass(cls, kw_only=True)  # type: ignore[assignment]  # the same class, made a dataclass
    if cls.KIND in REGISTRY:
        raise TypeError(f"message kind {cls.KIND!r} declared twice")
    REGISTRY[cls.KIND] = cls
    return cls


# --- training messages ---


@message
class TransitionBatch(Message):
    """B n-step transitions from one actor. Frames are uint8 (C, H, W), sent once each and named by
    per-incarnation ids, so consecutive transitions that share an observation share its bytes."""

    KIND = "transition_batch"
    actor_id: int = scalar(int, "actor that produced the batch")
    incarnation: int = scalar(int, "random id of this actor process; a restarted actor gets a new one")
    seq: int = scalar(int, "per-(actor, incarnation) batch counter, starting at 0, no gaps")
    policy_version: int = scalar(int, "version of the weights that chose the actions")
    sent_at: float = scalar(float, "sender's time.time() when the batch was formed (latency measurement)")
    frames: np.ndarray = array(
        "uint8",
        ("F", "C", "H", "W"),
        "camera frames this batch is the first to reference; each frame goes on the wire once, whether s_t or s_{t+k}",
    )
    frame_ids: np.ndarray = array("int64", ("F",), "per-incarnation ids of those frames", low=0)
    obs_id: np.ndarray = array("int64", ("B",), "frame id of s_t (in this or an earlier batch)", low=0)
    action: np.ndarray = array("int64", ("B",), "a_t", low=0, below="NUM_ACTIONS")
    next_obs_id: np.ndarray = array("int64", ("B",), "frame id of s_{t+k} (k <= n)", low=0)
    reward: np.ndarray = array("float32", ("B",), "sum_{i<k} gamma^i r_{t+i}")
    done: np.ndarray = array("bool", ("B",), "episode ended at t+k (terminated or truncated)")
    terminated: np.ndarray = array("bool", ("B",), "episode ended in a terminal state: no bootstrap")
    discount: np.ndarray = array("float32", ("B",), "gamma^k, the bootstrap factor", low=0.0, high=1.0)
    priority: np.ndarray = array("float32", ("B",), "initial priority |n-step TD error|", low=0.0)
    guide: np.ndarray = array(
        "float32",
        ("B", "NUM_ACTIONS"),
        "per-action targets from a privileged planner "
        "at s_t (guided Q-learning); present when the env supplies info['guide']",
        optional=True,
    )
    has_guide: np.ndarray = array("bool", ("B",), "which rows of guide hold a planner target", optional=True)

    def __len__(self) -> int:
        return int(self.action.shape[0])


#: flat wire field -> TorchRL TensorDict key (per-transition fields; frames are stored apart and
#: gathered into ``observation`` / ``("next", "observation")`` when the replay samples)
TRANSITION_TD_KEYS: dict[str, Any] = {
    "action": "action",
    "reward": ("next", "reward"),
    "done": ("next", "done"),
    "terminated": ("next", "terminated"),
    "discount": "discount",
    "priority": "td_error",
    "guide": "guide",
    "has_guide": "has_guide",
}


@message
class WeightsUpdate(Message):
    """The acting policy's parameters, learner -> actors."""

    KIND = "weights_update"
    version: int = scalar(int, "policy version: number of updates the learner had done")
    algorithm: str = scalar(str, "algorithm that produced the weights")
    tensors: dict = array_map("float32", "state_dict of the acting policy (lookout.networks.build_policy)")


@message
class ActorStats(Message):
    """Heartbeat and counters of one actor, every stats interval and once more at exit."""

    KIND = "actor_stats"
    actor_id: int = scalar(int, "actor id")
    incarnation: int = scalar(int, "random id of this actor process")
    pid: int = scalar(int, "process id")
    env_steps: int = scalar(int, "env steps taken by this incarnation")
    episodes: int = scalar(int, "episodes finished by this incarnation")
    transitions_published: int = scalar(int, "transitions put on the wire by this incarnation")
    batches_published: int = scalar(int, "batches put on the wire (= next seq)")
    transitions_dropped: int = scalar(int, "transitions dropped from a full backlog (no learner)")
    policy_version: int = scalar(int, "version of the weights in use (-1 = initial random weights)")
    weights_rejected: int = scalar(int, "weight updates that failed to decode or load")
    steps_per_s: float = scalar(float, "env steps per second since the last stats")
    return_mean: float = scalar(float, "mean return of episodes finished since the last stats", optional=True)
    final: bool = scalar(bool, "last message of this incarnation")
    credit_wait_s: float = scalar(
        float, "seconds this incarnation waited for credit (learner.rate_limit=hold)", default=0.0, low=0
    )
    episode_returns: np.ndarray = array("float32", ("R",), "returns of episodes finished since the last stats")
    frame: np.ndarray = array("uint8", ("H", "W", 3), "a camera thumbnail for the recording", optional=True)


@message
class LearnerStats(Message):
    """Counters of the learner, every stats interval and once more at exit."""

    KIND = "learner_stats"
    updates: int = scalar(int, "gradient updates done")
    policy_version: int = scalar(int, "version of the last published weights")
    transitions_accepted: int = scalar(int, "transitions inserted into replay")
    transitions_rejected: int = scalar(int, "transitions in rejected messages (1 per undecodable message)")
    messages_rejected: int = scalar(int, "messages rejected at the boundary")
    seq_gaps: int = scalar(int, "batches missing from per-actor sequence numbers")
    replay_size: int = scalar(int, "transitions in replay")
    priority_sum: float = scalar(float, "sum of replay priorities (sum-tree root)")
    env_steps: int = scalar(int, "env steps reported by all actors")
    transitions_published: int = scalar(int, "transitions actors report having published")
    actor_restarts: int = scalar(int, "actor incarnations seen beyond the first per actor id")
    bytes_received: int = scalar(int, "bytes of transition messages received")
    latency_ms_p50: float = scalar(float, "median publish-to-insert latency of recent batches, ms", optional=True)
    latency_ms_p99: float = scalar(
        float, "99th percentile publish-to-insert latency of recent batches, ms", optional=True
    )
    updates_per_s: float = scalar(float, "updates per second since the last stats")
    env_steps_per_s: float = scalar(float, "env steps per second since the last stats")
    loss: float = scalar(float, "mean loss since the last stats", optional=True)
    return_mean: float = scalar(float, "mean episode return reported since the last stats", optional=True)
    final: bool = scalar(bool, "last message of this learner process")
    actor_versions: np.ndarray = array("int64", ("A", 2), "(actor id, policy version) per live actor")


@message
class Control(Message):
    """A request to every process of a run."""

    KIND = "control"
    command: str = scalar(str, "'stop'")
    reason: str = scalar(str, "why")


@message
class Credit(Message):
    """How far each actor incarnation may publish while the learner holds the sample-to-insert
    ratio (learner.rate_limit=hold). The newest Credit replaces every earlier one."""

    KIND = "credit"
    learner_incarnation: int = scalar(int, "random id of the learner process that granted it")
    grants: np.ndarray = array(
        "int64", ("G", 3), "rows (actor_id, incarnation, seq): that incarnation may publish batches with seq < this"
    )


# --- robot topics (robot/<id>/...) ---


@message
class DriveCommand(Message):
    """Body velocity command for the differential drive."""

    KIND = "drive_command"
    incarnation: int = scalar(
        int, "sender's time.time_ns() at process start (lookout.gate.new_incarnation)", low=0, high=INT63
    )
    seq: int = scalar(
        int, "per-incarnation counter from 0; (incarnation, seq) must increase (lookout.gate)", low=0, high=INT63
    )
    stamp: float = scalar(float, "sender's time.time() when sent")
    linear: float = scalar(float, "forward speed, m/s")
    angular: float = scalar(float, "yaw rate, rad/s (positive = left)")


@message
class PanTiltCommand(Message):
    """Target angles for the pan-tilt head (the head slews at its maximum rate)."""

    KIND = "pan_tilt_command"
    incarnation: int = scalar(
        int, "sender's time.time_ns() at process start (lookout.gate.new_incarnation)", low=0, high=INT63
    )
    seq: int = scalar(
        int, "per-incarnation counter from 0; (incarnation, seq) must increase (lookout.gate)", low=0, high=INT63
    )
    stamp: float = scalar(float, "sender's time.time() when sent")
    pan: float = scalar(float, "target pan angle, rad (positive = left)")
    tilt: float = scalar(float, "target tilt angle, rad (positive = up)")


@message
class DriveState(Message):
    """Measured drive state and odometry."""

    KIND = "drive_state"
    stamp: float = scalar(float, "time of measurement")
    left_wheel: float = scalar(float, "left wheel angular velocity, rad/s")
    right_wheel: float = scalar(float, "right wheel angular velocity, rad/s")
    linear: float = scalar(float, "forward speed, m/s")
    angular: float = scalar(float, "yaw rate, rad/s")
    x: float = scalar(float, "odometry x, m")
    y: float = scalar(float, "odometry y, m")
    yaw: float = scalar(float, "odometry yaw, rad")


@message
class PanTiltState(Message):
    """Measured head angles."""

    KIND = "pan_tilt_state"
    stamp: float = scalar(float, "time of measurement")
    pan: float = scalar(float, "pan angle, rad")
    tilt: float = scalar(float, "tilt angle, rad")
    pan_velocity: float = scalar(float, "pan rate, rad/s")
    tilt_velocity: float = scalar(float, "tilt rate, rad/s")


@message
class CameraFrame(Message):
    """One camera image. rgb: uint8 (H, W, 3); depth: metres as float32 (H, W, 1);
    thermal: degrees Celsius as float32 (H, W, 1)."""

    KIND = "camera_frame"
    stream: str = scalar(str, "rgb, depth or thermal")
    seq: int = scalar(int, "frame counter of this stream")
    stamp: float = scalar(float, "capture time")
    rgb: np.ndarray = array("uint8", ("H", "W", 3), "colour image", optional=True)
    image: np.ndarray = array("float32", ("H", "W", 1), "depth (m) or temperature (C)", optional=True)


@message
class Estop(Message):
    """Emergency stop: every axis to idle, latched until re-armed."""

    KIND = "estop"
    stamp: float = scalar(float, "time sent")
    reason: str = scalar(str, "who / why")


@message
class BridgeControl(Message):
    """Lifecycle request to the bridge: configure, activate, deactivate, rearm."""

    KIND = "bridge_control"
    request: str = scalar(
        str, "configure | activate | deactivate | rearm (clears a latched e-stop and the axes' errors)"
    )
    stamp: float = scalar(float, "time sent")


@message
class BridgeStatus(Message):
    """The bridge's lifecycle state, latched faults and counters. The sim twin publishes it too
    (always ACTIVE, no CAN frames), so command decisions read the same on both."""

    KIND = "bridge_status"
    stamp: float = scalar(float, "time of report")
    state: str = scalar(str, "UNCONFIGURED | INACTIVE | ACTIVE | FAULT | ESTOP")
    fault: str = scalar(str, "reason of the latched fault or e-stop, '' when none")
    commands_accepted: int = scalar(int, "commands turned into frames")
    commands_rejected: int = scalar(int, "commands rejected (malformed, stale, not active)")
    frames_sent: int = scalar(int, "CAN frames sent")
    frames_received: int = scalar(int, "CAN frames received")
    watchdog_stops: int = scalar(int, "times the command watchdog zeroed the drive")
    commands_malformed: int = scalar(
        int, "of the rejected: undecodable, non-finite, wrong type or oversized", default=0
    )
    commands_stale: int = scalar(
        int,
        "of the rejected: stamp too old or in the future, or (incarnation, seq) not after the last accepted",
        default=0,
    )
    frames_rejected: int = scalar(int, "received CAN frames that failed to decode (garbage, wrong length)", default=0)
    refusal: str = scalar(str, "why the last lifecycle request was refused, '' when none", default="")
    last_rejection: str = scalar(str, "reason of the last rejected command (lookout.gate), '' when none", default="")


@message
class PilotStatus(Message):
    """What the pilot is doing and why, a few times a second."""

    KIND = "pilot_status"
    stamp: float = scalar(float, "time of report")
    state: str = scalar(str, "COMMANDING | HOLDING (not commanding: the robot's watchdog stops it)")
    reason: str = scalar(str, "why it holds ('' while commanding), e.g. 'rgb frame stale: 1.20 s > 0.50 s'")
    policy_version: int = scalar(int, "policy version of the bundle")
    decisions: int = scalar(int, "policy evaluations so far")
    commands_sent: int = scalar(int, "drive commands published so far")
    action: int = scalar(int, "last chosen action (-1 = none yet)")
    frames_rejected: int = scalar(int, "camera messages that failed to decode")
    # victim search (deploy/victim_pilot.py): what the thermal head covered so far; 0 / None otherwise
    positions_done: int = scalar(int, "victim search: path positions whose thermal image was taken", default=0)
    voxels_mapped: int = scalar(int, "victim search: occupied voxels of the map built so far", default=0)
    voxels_covered: int = scalar(int, "victim search: of those, voxels the thermal camera measured", default=0)
    dh_estimate: float = scalar(
        float, "victim search: self-supervised gain of the covered voxels, sum D_KL(psi || theta), nats", default=0.0
    )
    viewpoints: np.ndarray = array(
        "int64", ("P",), "victim search: viewpoint index taken at each position so far", low=0, optional=True
    )


@message
class ViewNavStatus(Message):
    """What ``lookout sdm repeat`` (view-sequence navigation, lookout.deploy.view_robot) is doing,
    a few times a second."""

    KIND = "view_nav_status"
    stamp: float = scalar(float, "time of report")
    status_seq: int = scalar(int, "counter of these reports, from 0", low=0, high=INT63)
    state: str = scalar(
        str,
        "FOLLOWING | SWITCHING (moved to the next leg since the last report) | LOST (stopped: reads out of the "
        "radius) | ARRIVED | HOLDING (not commanding: no fresh frame, or not started)",
    )
    seq: int = scalar(int, "sequence (route) of the view recalled last, -1 = none yet", low=-1, high=INT63)
    index: int = scalar(int, "index of that view in its sequence, -1 = none yet", low=-1, high=INT63)
    distance: float = scalar(float, "per-pixel L1 distance to that view, -1 = none yet", low=-1.0, high=255.0)
    radius: float = scalar(float, "the memory's activation radius (per pixel)", low=0.0, high=255.0)
    leg: int = scalar(int, "leg of the plan being followed, from 0", low=0, high=INT63)
    plan: str = scalar(str, "the planned legs 'seq:from-to ...' ('' before the start is known)")
    reason: str = scalar(str, "why it holds, is lost or arrived ('' while following)")
    reads: int = scalar(int, "memory reads (live views) so far", low=0, high=INT63)
    commands_sent: int = scalar(int, "drive commands published so far", low=0, high=INT63)
    frames_rejected: int = scalar(int, "camera messages that failed to decode", low=0, high=INT63)


# --- interestingness (lookout interest) ---


@message
class InterestScore(Message):
    """How interesting one camera frame is to the robot's visual memory (lookout/interest.py)."""

    KIND = "interest_score"
    stamp: float = scalar(float, "time of scoring")
    frame_stamp: float = scalar(float, "capture time of the scored rgb frame")
    frame_seq: int = scalar(int, "seq of the scored rgb CameraFrame", low=0, high=INT63)
    level: float = scalar(float, "1 - cos(code, memory read) averaged over the map: 0 = familiar", low=0.0, high=2.0)
    smoothed: float = scalar(float, "exponential moving average of level (interest.smoothing)", low=0.0, high=2.0)
    flagged: bool = scalar(bool, "smoothed >= threshold")
    fleet_maps: int = scalar(int, "fleet feature maps written into the memory so far", low=0, high=INT63)
    fleet_rejected: int = scalar(
        int, "fleet messages rejected (oversize, undecodable, wrong shape, out of range)", low=0, high=INT63
    )
    last_rejection: str = scalar(str, "reason of the last rejected fleet message, '' when none", default="")
    threshold: float = scalar(
        float, "the flag threshold: interest.threshold, or the calibrated memory's", low=0.0, high=2.0, default=0.0
    )


@message
class UninterestingMap(Message):
    """An encoder feature map that a robot or an operator has seen enough of; every robot of the fleet
    writes it into its memory and stops flagging what resembles it. Receivers pin C, H, W to their
    encoder's and bound the size (interest.max_map_bytes)."""

    KIND = "uninteresting_map"
    stamp: float = scalar(float, "time sent")
    sender: str = scalar(str, "robot id or operator name")
    code: np.ndarray = array("float32", ("C", "H", "W"), "encoder feature map (ReLU codes: >= 0)", low=0.0, high=1e4)
