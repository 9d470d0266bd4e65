"""Every Zenoh key expression Lookout uses. Key strings appear nowhere else.

Training keys live under ``lookout/<run>/...``; robot keys under ``robot/<id>/...`` are shared
by the sim twin, the bridge and the pilot, so a pilot cannot tell simulation from hardware.
"""

from __future__ import annotations

import re

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check(part: str | int, what: str) -> str:
    s = str(part)
    if s == "*":
        return s
    if not _NAME.match(s):
        raise ValueError(f"{what} {s!r} may only contain letters, digits, '_' and '-'")
    return s


def everything() -> str:
    """Every key (access-control rules that apply to all of them)."""
    return "**"


# --- training (lookout/<run>/...) ---


def transitions(run: str, actor_id: int | str = "*") -> str:
    """TransitionBatch, actor -> learner (``*`` subscribes to every actor)."""
    return f"lookout/{_check(run, 'run')}/transitions/{_check(actor_id, 'actor id')}"


def weights(run: str) -> str:
    """WeightsUpdate, learner -> actors, published every K updates."""
    return f"lookout/{_check(run, 'run')}/weights"


def weights_latest(run: str) -> str:
    """Queryable on the learner: replies with the current WeightsUpdate (for a (re)starting actor)."""
    return f"lookout/{_check(run, 'run')}/weights_latest"


def actor_stats(run: str, actor_id: int | str = "*") -> str:
    """ActorStats heartbeat, actor -> learner / supervisor."""
    return f"lookout/{_check(run, 'run')}/stats/actor/{_check(actor_id, 'actor id')}"


def learner_stats(run: str) -> str:
    """LearnerStats, learner -> supervisor / viewers."""
    return f"lookout/{_check(run, 'run')}/stats/learner"


def credit(run: str) -> str:
    """Credit, learner -> actors: how far each actor may publish (learner.rate_limit=hold)."""
    return f"lookout/{_check(run, 'run')}/credit"


def control(run: str) -> str:
    """Control (e.g. stop), learner or supervisor -> every process of the run."""
    return f"lookout/{_check(run, 'run')}/control"


# --- robot (robot/<id>/...) ---


def robot_cmd_drive(robot_id: str) -> str:
    """DriveCommand, pilot -> sim twin / bridge."""
    return f"robot/{_check(robot_id, 'robot id')}/cmd/drive"


def robot_cmd_pan_tilt(robot_id: str) -> str:
    """PanTiltCommand, pilot -> sim twin / bridge."""
    return f"robot/{_check(robot_id, 'robot id')}/cmd/pan_tilt"


CAMERA_STREAMS = ("rgb", "depth", "thermal")


def robot_camera(robot_id: str, stream: str) -> str:
    """CameraFrame for one stream (rgb, depth, thermal), camera / sim twin -> pilot."""
    if stream not in CAMERA_STREAMS and stream != "*":
        raise ValueError(f"camera stream {stream!r} is not one of {CAMERA_STREAMS}")
    return f"robot/{_check(robot_id, 'robot id')}/camera/{stream}"


def robot_state_drive(robot_id: str) -> str:
    """DriveState (wheel velocities, odometry), sim twin / bridge -> pilot."""
    return f"robot/{_check(robot_id, 'robot id')}/state/drive"


def robot_state_pan_tilt(robot_id: str) -> str:
    """PanTiltState (angles), sim twin / bridge -> pilot."""
    return f"robot/{_check(robot_id, 'robot id')}/state/pan_tilt"


def robot_estop(robot_id: str) -> str:
    """Estop: anyone -> bridge; latches until an explicit re-arm on bridge/control."""
    return f"robot/{_check(robot_id, 'robot id')}/estop"


def robot_bridge_status(robot_id: str) -> str:
    """BridgeStatus (lifecycle state, faults, counters), bridge -> anyone."""
    return f"robot/{_check(robot_id, 'robot id')}/bridge/status"


def robot_pilot_status(robot_id: str) -> str:
    """PilotStatus (commanding or holding, and why), pilot -> anyone."""
    return f"robot/{_check(robot_id, 'robot id')}/pilot/status"


def robot_sdm_status(robot_id: str) -> str:
    """ViewNavStatus (FOLLOWING | SWITCHING | LOST | ARRIVED | HOLDING, with seq, index, distance,
    plan, reason), lookout sdm repeat -> anyone."""
    return f"robot/{_check(robot_id, 'robot id')}/sdm/status"


def robot_bridge_control(robot_id: str) -> str:
    """BridgeControl requests (configure, activate, deactivate, rearm), operator -> bridge."""
    return f"robot/{_check(robot_id, 'robot id')}/bridge/control"


def robot_interest(robot_id: str) -> str:
    """InterestScore of each camera frame (level, smoothed, flagged), lookout interest -> anyone."""
    return f"robot/{_check(robot_id, 'robot id')}/interest"


# --- fleet (fleet/<name>/...) ---


def fleet_uninteresting(fleet: str) -> str:
    """UninterestingMap: a feature map seen enough, robot or operator -> every robot's interest memory."""
    return f"fleet/{_check(fleet, 'fleet')}/uninteresting"
