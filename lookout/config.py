"""The one typed config of Lookout.

Every process parses the same :class:`Config` (CleanRL's ``Args``, Acme's per-agent config):
defaults here, then a YAML file (``--config``), then environment variables
(``LOOKOUT_<SECTION>__<FIELD>=value``, used by compose), then CLI flags (``--set
section.field=value`` and the named shortcuts, declared once in :mod:`lookout.flags`). Every field
has a type, a default and a one-line doc. Unknown keys and values that do not parse are a
:class:`ConfigError`.

Sections: the shared ones (run, transport, env, net, actor, learner, robot, bridge, deploy), then
one per task and one per algorithm, the ones in use selected by ``env.task`` (:data:`TASK_SECTIONS`:
seek, nav, vision, victim) and ``learner.algorithm`` (:data:`ALGORITHM_SECTIONS`: trimmed, tabular,
guided). Keys renamed by that split are in :data:`RENAMED`.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A config value or key that does not fit the schema."""


def doc(default: Any, text: str) -> Any:
    """A dataclass field with a default and its one-line doc."""
    if isinstance(default, (list, dict, tuple)):
        return field(default_factory=lambda: type(default)(default), metadata={"doc": text})
    return field(default=default, metadata={"doc": text})


@dataclass
class RunConfig:
    name: str = doc("default", "run id: the <run> in every lookout/<run>/... key")
    run_dir: str = doc(
        "", "directory for config.yaml, metrics, checkpoints, recording, summary ('' = runs/<name>-<time>)"
    )
    seed: int = doc(0, "base seed; actor K uses seed + 1000*K, env j of it + j")
    env_steps: int = doc(20_000, "stop once actors have taken this many env steps in total (0 = never)")
    resume: bool = doc(False, "learner restores the latest checkpoint in run_dir before training")
    stats_interval_s: float = doc(1.0, "seconds between stats messages and metrics rows")
    rerun: bool = doc(True, "write a rerun recording (recording.rrd) in the run dir")
    rerun_frame_interval_s: float = doc(5.0, "seconds between camera frames sent to the recording")
    stop_drain_timeout_s: float = doc(15.0, "at stop, how long the learner waits for in-flight batches")


@dataclass
class TransportConfig:
    router_endpoint: str = doc("tcp/127.0.0.1:7447", "the router listens here and every process connects here")
    connect_timeout_s: float = doc(30.0, "how long a process retries connecting to the router at start")
    max_transition_bytes: int = doc(32 * 2**20, "decoder rejects transition batches larger than this")
    max_weights_bytes: int = doc(256 * 2**20, "decoder rejects weight updates larger than this")
    max_stats_bytes: int = doc(2 * 2**20, "decoder rejects stats / control messages larger than this")


@dataclass
class EnvConfig:
    """What every task shares: the task, the cameras and the physics. A task's own settings live in
    its section (TASK_SECTIONS: seek, nav, vision, victim)."""

    task: str = doc(
        "victim_search",
        "the task: a name in envs.registry (victim_search: the flagship, guided Q for a pan-tilt thermal camera; seek: pan a camera onto a red target, the fast spine task; line_tracking, obstacle_avoidance, vision_line, vision_obstacle), 'module:callable' (your own make_env(cfg) -> env) or 'gym:<id>' (a registered Gymnasium id); the env contract: envs/registry.py, docs/user-envs.md",
    )
    width: int = doc(48, "camera image width in pixels")
    height: int = doc(24, "camera image height in pixels")
    fov_deg: float = doc(60.0, "horizontal field of view of the camera")
    episode_steps: int = doc(
        0,
        "steps per episode before truncation (0 = the task's own: seek 24, line_tracking 120, obstacle_avoidance 200; victim_search: victim.positions)",
    )
    physics_hz: float = doc(60.0, "robot tasks and sim twin: physics steps per simulated second")
    thermal_fov_deg: float = doc(24.0, "horizontal field of view of the thermal camera (narrower than fov_deg)")
    thermal_noise_c: float = doc(0.2, "thermal sensor noise (NETD), standard deviation in degrees C")


@dataclass
class SeekConfig:
    """The seek task: pan a camera onto a red target (envs/seek.py)."""

    pan_step_deg: float = doc(15.0, "pan change per turn action")
    distractors: int = doc(2, "coloured decoy objects in the scene")
    last_action: bool = doc(
        True,
        "a 4th observation channel with the pan unit's last command (proprioception): without it out-of-view views look alike and a memoryless policy cannot hold a search direction",
    )


@dataclass
class NavConfig:
    """The simulated robot's navigation tasks (envs/tasks.py: line_tracking, obstacle_avoidance; the vision tasks wrap them)."""

    layout: str = doc("train", "'train' layouts, or 'eval' (unseen seeds, sharper corners, two obstacles)")
    corridor_min_corner_deg: float = doc(
        20.0,
        "obstacle tasks: training corridors' corners are drawn from this to 90 degrees (eval corridors: one right angle, one of 50-75)",
    )
    obs_channels: str = doc("", "observation channels from gray,rgb,depth,thermal ('' = task default)")
    control_period_s: float = doc(
        0.5, "simulated seconds per env step (the paper's control period; the pilot decides at this rate)"
    )


@dataclass
class VisionConfig:
    """The vision tasks vision_line / vision_obstacle (envs/vision_nav.py): recognizer state -> tabular Q."""

    recognizer: str = doc(
        "", "recognizer file (.npz from lookout eval vision-nav; '' = runs/vision_nav/recognizer_<task>.npz)"
    )
    width: int = doc(80, "camera width before the 40x30 resize")
    height: int = doc(40, "camera height before the 40x30 resize")
    obstacle_fov_deg: float = doc(90.0, "vision_obstacle: horizontal field of view of its wide-angle camera")
    obstacle_tilt_deg: float = doc(-30.0, "vision_obstacle: camera pitch in degrees (negative = down)")
    obstacle_min_speed_mps: float = doc(
        0.2, "vision_obstacle: the speed actions never go below this (0 = the robot may stop)"
    )
    line_states: int = doc(7, "vision_line: states = bins of the recognizer output in [-1, 1]")
    visual_states: int = doc(5, "vision_obstacle: visual states = bins of the recognizer output in [-1, 1]")
    speed_states: int = doc(6, "vision_obstacle: velocity states = speed 0..1 m/s in 0.2 m/s steps")
    episode_log: str = doc("", "append one JSON line per finished episode to this file ('' = off)")


@dataclass
class NetConfig:
    channels: tuple = doc((16, 32), "conv channels of the Q-network torso")
    hidden: int = doc(128, "width of the fully connected layer")


@dataclass
class ActorConfig:
    num_actors: int = doc(2, "actor processes that `lookout train` starts")
    envs_per_actor: int = doc(4, "environments stepped in-process by each actor")
    eps_base: float = doc(0.4, "Ape-X epsilon base: eps_i = eps_base ** (1 + eps_alpha * i / (N - 1))")
    eps_alpha: float = doc(7.0, "Ape-X epsilon exponent spread")
    n_step: int = doc(3, "n of the n-step returns formed on the actor")
    publish_batch: int = doc(32, "transitions per published batch")
    startup_wait_s: float = doc(60.0, "how long an actor waits at start for the learner to subscribe")
    learner_absent_s: float = doc(
        30.0,
        "stop stepping after this long without a sign of the learner (its stats, weights or credit) until it is back (0 = never)",
    )
    backlog_batches: int = doc(
        2000, "batches held while no learner subscribes; beyond this the oldest are dropped (counted)"
    )
    frame_interval_s: float = doc(5.0, "seconds between camera thumbnails sent in actor stats (0 = never)")
    max_steps_per_s: float = doc(0.0, "throttle each actor to this many env steps/s (0 = as fast as it can)")
    follow_expert_start: float = doc(
        -1.0,
        "probability of taking the env's info['expert_action'] at start (guided Q; 0 = never; -1 = auto: 1 for guided_q, else 0)",
    )
    follow_expert_steps: int = doc(
        0,
        "env steps of one actor over which that probability decays linearly to 0 (0 = auto: 80% of run.env_steps / num_actors, 50 000 when the run has no limit)",
    )


@dataclass
class LearnerConfig:
    algorithm: str = doc(
        "auto",
        "loss / algorithm name in learner.losses (auto = the task's own: config.TASK_ALGORITHM, else double_dqn)",
    )
    gamma: float = doc(0.95, "discount per env step")
    lr: float = doc(5e-4, "Adam learning rate")
    batch_size: int = doc(64, "transitions per update")
    replay_capacity: int = doc(50_000, "transitions the replay holds")
    frame_capacity_factor: float = doc(
        1.07,
        "frame slots per transition slot: a frame is stored once, so ~1 + 1/episode length is needed (short episodes: raise it; replay/stale_samples counts overwritten frames)",
    )
    priority_alpha: float = doc(0.6, "prioritized replay exponent alpha")
    priority_beta: float = doc(0.4, "importance-sampling exponent beta")
    learning_starts: int = doc(500, "transitions in replay before the first update")
    samples_per_insert: float = doc(
        8.0,
        "sampled / inserted transitions: an upper bound (the learner waits for data beyond it); with rate_limit=hold also the ratio actors are held to",
    )
    prefetch: bool = doc(
        True,
        "draw the next batch on a worker thread while the update runs (learner/replay.py); false: draw it when the update starts",
    )
    device: str = doc(
        "auto",
        "where the networks train: auto (the first CUDA GPU torch sees, else cpu), cpu, cuda or cuda:N; the replay stays in host memory",
    )
    rate_limit: str = doc(
        "hold",
        "hold: actors wait for credit so the ratio stays at samples_per_insert (Reverb's SampleToInsertRatio; reaches a good policy sooner on 2 cores, docs/learning-speed.md); none: actors never wait (the ratio falls when the learner is short of CPU)",
    )
    rate_error_buffer: int = doc(
        0,
        "rate_limit=hold: transitions actors may run ahead of samples / samples_per_insert (0 = 4 batches per live actor)",
    )
    credit_interval_s: float = doc(
        0.05, "rate_limit=hold: seconds between credit messages when the grants have not changed"
    )
    target_update_interval: int = doc(200, "updates between hard target-network copies")
    publish_interval: int = doc(20, "updates between weight broadcasts")
    checkpoint_interval_s: float = doc(30.0, "seconds between checkpoints (one more is written at stop)")
    keep_checkpoints: int = doc(2, "checkpoints kept in run_dir/checkpoints")
    max_grad_norm: float = doc(10.0, "gradient norm clip")
    max_updates: int = doc(0, "stop after this many updates (0 = never)")
    min_updates: int = doc(
        0,
        "the run does not end at run.env_steps before this many updates (0 = no minimum): ends a short run on progress, not on how fast actors are next to the learner",
    )


@dataclass
class TrimmedConfig:
    """trimmed and clipped_double_q (learner/losses/trimmed.py; guided_q's trimmed rows too)."""

    candidates: int = doc(
        2, "C, the top-C actions of Q^U searched by Q^P (1..num_actions; num_actions = clipped double Q)"
    )
    use_target: bool = doc(True, "bootstrap from hard-copied target twins (else from the online twins)")


@dataclass
class TabularConfig:
    """tabular_q (learner/losses/tabular_q.py): a Q-table over the vision tasks' discrete states."""

    lr: float = doc(0.2, "learning rate alpha of the per-sample Q-learning update")
    lr_decay_updates: int = doc(
        0, "alpha falls linearly from lr to lr_final over this many updates, then stays (0 = constant lr)"
    )
    lr_final: float = doc(0.002, "alpha after lr_decay_updates updates")


@dataclass
class GuidedConfig:
    """guided_q (learner/losses/guided.py): guided Q-learning from the planner's targets (victim search)."""

    gain_net_path: str = doc("", "weights of a pretrained gain sub-network g(x) to start from ('' = none)")
    freeze_gain_updates: int = doc(0, "updates with g(x) frozen before fine-tuning g and q together")
    trimmed_mix: bool = doc(
        False, "trimmed-Q TD targets (trimmed.candidates) for transitions without planner targets (guided + trimmed)"
    )


@dataclass
class RobotConfig:
    """Physical constants of the robot, shared by the simulator, the sim twin and the bridge's limits."""

    robot_id: str = doc("r1", "the <id> in robot/<id>/... keys")
    wheel_radius_m: float = doc(0.08, "drive wheel radius")
    track_width_m: float = doc(0.42, "distance between the left and right wheel contact lines")
    max_linear_mps: float = doc(1.0, "forward speed limit")
    max_angular_rps: float = doc(2.0, "yaw-rate limit")
    max_wheel_speed_rps: float = doc(12.5, "wheel angular speed limit, rad/s")
    max_wheel_accel_rps2: float = doc(25.0, "wheel angular acceleration limit, rad/s^2")
    pan_min_rad: float = doc(-2.6, "pan joint lower limit")
    pan_max_rad: float = doc(2.6, "pan joint upper limit")
    tilt_min_rad: float = doc(-0.8, "tilt joint lower limit (negative = down)")
    tilt_max_rad: float = doc(0.6, "tilt joint upper limit")
    pan_slew_rps: float = doc(1.5, "maximum pan rate, rad/s")
    tilt_slew_rps: float = doc(1.0, "maximum tilt rate, rad/s")
    watchdog_timeout_s: float = doc(0.25, "no drive command for this long -> zero wheel velocity (sim twin and bridge)")
    state_rate_hz: float = doc(50.0, "rate of robot/<id>/state/* messages")
    camera_rate_hz: float = doc(10.0, "rate of robot/<id>/camera/* messages")


@dataclass
class BridgeConfig:
    """The hardware bridge (Zenoh <-> CAN, ODrive CAN Simple axes) and its device emulator."""

    can_interface: str = doc(
        "socketcan", "python-can interface: socketcan (robot), slcan (serial line), virtual (tests)"
    )
    can_channel: str = doc("can0", "python-can channel: can0, a serial port for slcan, a virtual bus name")
    can_bitrate: int = doc(500_000, "CAN bitrate, bit/s (slcan sets it on the adapter)")
    node_left: int = doc(0, "CAN Simple node id of the left wheel axis (0..63)")
    node_right: int = doc(1, "CAN Simple node id of the right wheel axis")
    node_pan: int = doc(2, "CAN Simple node id of the pan axis")
    node_tilt: int = doc(3, "CAN Simple node id of the tilt axis")
    wheel_gear_ratio: float = doc(1.0, "motor turns per wheel turn")
    pan_gear_ratio: float = doc(1.0, "motor turns per pan joint turn")
    tilt_gear_ratio: float = doc(1.0, "motor turns per tilt joint turn")
    wheel_directions: tuple = doc((1, -1), "sign of motor turns per forward wheel turn (left, right): mirrored motors")
    control_period_s: float = doc(
        0.01, "bridge loop period: setpoints are re-sent (and the axes' watchdogs fed) this often"
    )
    heartbeat_period_s: float = doc(0.1, "axis heartbeat period (emulator sends at it; bridge expects it)")
    missed_heartbeats: int = doc(3, "heartbeat periods without a heartbeat before an axis counts as silent")
    encoder_period_s: float = doc(0.01, "encoder estimate period of the emulated axes")
    axis_watchdog_s: float = doc(0.5, "the axes' own watchdog: no frame for this long -> axis error and idle")
    axis_time_constant_s: float = doc(0.05, "first-order time constant of the emulated axes' motion")
    status_rate_hz: float = doc(5.0, "rate of robot/<id>/bridge/status (state/* use robot.state_rate_hz)")
    max_command_age_s: float = doc(0.5, "commands stamped longer ago than this are stale and dropped")
    max_message_bytes: int = doc(4096, "robot messages larger than this are rejected unread")
    auto_configure: bool = doc(True, "configure at start (open bus, wait for heartbeats); activation stays explicit")
    estop_odrive_frame: bool = doc(
        False, "on e-stop also send CAN Simple Estop (0x002) besides idle, so axes latch an error"
    )
    state_dir: str = doc(
        "",
        "where the bridge keeps state that must survive a restart (the e-stop latch); '' = $XDG_STATE_HOME/lookout or ~/.local/state/lookout",
    )
    can_write_retries: int = doc(
        3, "a failed CAN write is retried this many times within the axes' watchdog budget before the bridge faults"
    )
    inbox_limit: int = doc(256, "robot messages queued per key before the oldest are dropped (and counted)")


@dataclass
class DeployConfig:
    """The policy on the robot: the pilot, the camera publisher, the systemd units (lookout export / pilot / camera / deploy)."""

    control_rate_hz: float = doc(
        0.0, "pilot: policy decisions per second (0 = 1 / env.control_period_s, the rate it was trained at)"
    )
    command_rate_hz: float = doc(
        10.0, "pilot: the current command is re-sent this often (must beat robot.watchdog_timeout_s)"
    )
    max_frame_age_s: float = doc(0.5, "pilot: a camera frame older than this is stale -> stop commanding")
    camera_device: str = doc("/dev/video0", "camera: V4L2 device, a video file or an image folder")
    camera_width: int = doc(0, "camera: published width in pixels (0 = env.width)")
    camera_height: int = doc(0, "camera: published height in pixels (0 = env.height)")
    install_root: str = doc("/opt/lookout", "deploy: where code, bundle and venv live on the robot")
    python: str = doc("/opt/lookout/venv/bin/python", "deploy: the robot's Python that runs the units")
    watchdog_sec: float = doc(
        5.0, "deploy: systemd WatchdogSec of the units (the processes notify WATCHDOG=1 well within it)"
    )


@dataclass
class VictimConfig:
    """Victim search with a pan-tilt thermal camera (guided Q-learning, envs/victim)."""

    layout: str = doc(
        "maze",
        "scene generator: 'maze' (a corridor along the path, rooms entered through doorways) or 'strip' (the open strip with side walls and partitions, before 2026-12-15)",
    )
    map_lag: int = doc(
        1,
        "positions between the map a viewpoint decision sees and the position it is for: 1 = the paper's Algorithm 1 (chosen at k-1 while the robot moves to k), 0 = after the RGB-D frames of k",
    )
    positions: int = doc(14, "K, positions of the known path through the scene")
    viewpoints: int = doc(13, "N, discrete thermal viewpoints (13, 7 or 25 over span_deg; 24 with span_deg=360)")
    span_deg: float = doc(180.0, "angular span of the viewpoints (180: -90..90 deg about the path; 360: all round)")
    max_step_deg: float = doc(30.0, "motion constraint: the next viewpoint is at most this far from the current one")
    horizon: int = doc(6, "planning horizon of the MILP coverage planner, positions")
    voxel_m: float = doc(0.1, "voxel edge of the map")
    gain_mode: str = doc(
        "models",
        "voxel probabilities: 'models' (trained S_theta / S_psi CNNs) or 'ground_truth' (analytic stand-in from labels, ablation)",
    )
    gain_target: str = doc(
        "dh",
        "gain the planner and reward use: 'dh' (labelled cross-entropy drop) or 'kl' (self-supervised D_KL(psi || theta))",
    )
    seg_model_path: str = doc(
        "",
        "cache of the trained segmentation models ('' = ~/.cache/lookout/victim_seg-<layout>.pt); trained on first use on the layout's scenes",
    )
    guide: bool = doc(
        True, "compute info['guide'] (relative targets q'/q*) and info['expert_action'] with the MILP at every step"
    )
    state_gain: str = doc(
        "map",
        "state plane 0: 'map' (gain of the mapped voxels, as greedy and optimal-incomplete see it) or 'rgbd' (S_theta entropy: RGB-D only)",
    )
    features: str = doc(
        "dH+D+dH_cog", "state planes the policy sees: 'dH', 'dH+D' or 'dH+D+dH_cog' (see envs/victim/env.py)"
    )
    reward_scale: float = doc(0.1, "reward = reward_scale * gain (nats) of the newly covered voxels")
    astar_max_nodes: int = doc(100_000, "A* baseline: expanded-node limit")
    min_gain: float = doc(0.05, "voxel gains below this (nats) count as 0: the noise floor of near-certain background")
    solver: str = doc(
        "auto",
        "exact horizon planner: 'milp' (HiGHS), 'enumerate' (vectorized), 'auto' (enumerate when <= 1 M sequences)",
    )
    scene_pool: int = doc(
        192,
        "training scenes (seeds 0..scene_pool-1) an actor's envs cycle through, each built once per process on first use (~0.7 s: rendering + segmentation; ~1 MB kept); 0 = a new scene every episode",
    )
    guide_prob: float = doc(
        1.0, "probability that a step's info carries the planner's guide (< 1: some transitions have no target)"
    )


#: the routes task's scenarios (envs/routes.py; urban_blocked is outside the eval's default set),
#: seed streams (in stream-id order) and merge headings; the config and route_pair check against these
ROUTE_SCENARIOS = ("country", "urban", "urban_changed", "urban_blocked")
ROUTE_SPLITS = ("train", "eval")
ROUTE_HEADINGS = ("same", "opposite")


@dataclass
class RoutesConfig:
    """The routes task (envs/routes.py): route pairs in an 8 x 8 m arena for view-sequence navigation (docs/view-sequence-nav.md)."""

    scenario: str = doc(
        "country",
        "country (textured panorama walls), urban (box buildings, cars, signs), urban_changed (urban plus one car beside the shared segment on the side L2 comes from, added after teaching) or urban_blocked (that car across the segment, in front of L2's approach)",
    )
    split: str = doc(
        "train",
        "seed stream of the layouts: 'train' (radius calibration) or 'eval' (held-out pairs); the reset seed picks the pair in it",
    )
    heading: str = doc(
        "same", "'same': L2 joins L1 in the same heading; 'opposite': L2 runs the shared segment the other way"
    )
    start: str = doc("L1", "where reset puts the robot: the start of L1 or L2")
    changed: bool = doc(
        False,
        "urban_changed's (urban_blocked's) car is in the scene (the eval adds it after teaching; the sim twin shows it when set)",
    )
    width: int = doc(80, "camera width in pixels (the paper's 80 x 64 = 5120-byte view)")
    height: int = doc(64, "camera height in pixels")
    fov_deg: float = doc(40.0, "horizontal field of view (the paper's camera: about 40 degrees)")
    control_period_s: float = doc(0.1, "simulated seconds per env step (one camera frame at 10 Hz)")


@dataclass
class SdmConfig:
    """View-sequence navigation with a sparse distributed memory (lookout sdm teach|repeat, lookout eval sdm-nav)."""

    radius: float = doc(
        0.0,
        "activation radius, mean absolute grey-level difference per pixel (0 = the radius stored in the memory file; lookout eval sdm-nav calibrates it)",
    )
    min_locations: int = doc(1, "Randomised Reallocation: a datum is stored in at least this many hard locations")
    alpha: float = doc(1.0, "learning rate of h_t = h_{t-1} + alpha (x - h_{t-1}); 1 = one-shot")
    spread: int = doc(
        2, "Randomised Reallocation: a new location is the datum's address plus up to this many grey levels per pixel"
    )
    filtering: bool = doc(True, "store a view only when no location lies within the radius (paper 5.1)")
    filter_own_sequence: bool = doc(
        False,
        "filter and write a taught view against its own route's views only (the sequence id as an address coordinate, as the restricted reads); False: against the whole memory",
    )
    write_fraction: float = doc(
        0.7,
        "filtering and SDM writes use this fraction of the activation radius (1 = the paper's 5.1: the activation radius; smaller stores views closer together, reads still use the full radius)",
    )
    teach_shift_px: int = doc(
        2,
        "teach: the reads that find connection points A and B take the least distance over horizontal shifts of +- this many pixels (+-1 degree at 2), so routes taught a degree or two apart in heading still connect (0 = plain L1 reads; at 4, urban eval pairs 12 and 16 made a false connection)",
    )
    connect_hits: int = doc(3, "consecutive reads within the radius of another route that establish connection point A")
    split_misses: int = doc(3, "consecutive reads out of the radius that mark the divergence B")
    lost_reads: int = doc(3, "consecutive reads out of the radius after which the navigator stops (LOST)")
    window_back: int = doc(2, "read window: stored views behind the last match")
    window_ahead: int = doc(8, "read window: stored views ahead of the last match")
    progress_motion: bool = doc(
        False,
        "repeat: when the read recalls a view behind the furthest one matched on the leg, execute the furthest one's motion (never an older stretch's)",
    )
    arrive_s: float = doc(
        1.0,
        "repeat: reads leaving the radius once the furthest view matched was taught within this many seconds of the goal view end the run ARRIVED, not LOST (0 = only once the goal view itself was matched)",
    )
    max_shift_px: int = doc(8, "lateral correction: horizontal shifts searched, +- pixels")
    read_trim: float = doc(
        0.25,
        "shift-tolerant reads: the distance leaves out this fraction of the columns, those that differ most (an occluder in part of the view)",
    )
    shift_from_read: bool = doc(
        True,
        "repeat: the drift correction uses the shift the shift-tolerant read found (L1 on the views); False: a separate search on patch-normalised views (best_shift)",
    )
    turn_lead: bool = doc(
        False,
        "repeat: the drift correction aims at the heading the recalled view's motion has reached since it was first recalled, not at the view's own heading (in a turn the robot is past the view it recalls)",
    )
    timed: bool = doc(
        False,
        "repeat: execute the motion of the stored view whose taught stretch holds the taught time reached (the last view passed, at its nearest read, plus the time since), and take the correction's shift from that view's nearest read, less the turn commanded since (past a view, its magnification reads as a turn)",
    )
    frame_period_s: float = doc(0.1, "repeat: seconds between the camera frames the navigator reads (turn_lead, timed)")
    read_shift_px: int = doc(
        8,
        "repeat: shift-tolerant reads, the distance to a stored view is the least over horizontal shifts of +- this many pixels, and that shift drives the lateral correction (0 = plain L1 reads, the shift from a search of +- max_shift_px)",
    )
    drift_gain: float = doc(2.0, "lateral correction: yaw rate per radian of image shift, 1/s")
    speed_mps: float = doc(0.3, "forward speed while teaching and repeating")
    turn_step_rps: float = doc(
        0.15,
        "yaw rate between neighbouring motions: motion k of 0..8 turns at (k - 4) times this (4 = straight, 0 = sharpest right)",
    )
    max_frame_age_s: float = doc(0.5, "repeat: a camera frame older than this is stale -> hold (stop commanding)")
    command_rate_hz: float = doc(
        10.0, "repeat: the current command is re-sent this often (must beat robot.watchdog_timeout_s)"
    )


@dataclass
class InterestConfig:
    """Interestingness with a visual memory that loses interest (lookout/interest.py: lookout interest, lookout eval interestingness, lookout prepare --task tunnels)."""

    encoder_path: str = doc(
        "",
        "the long-term stage's autoencoder ('' = ~/.cache/lookout/interest_ae.pt); lookout prepare --task tunnels trains it on first use",
    )
    memory_size: int = doc(100, "N, cubes in the visual memory")
    gamma_r: float = doc(5.0, "read sharpness: weights softmax(gamma_r tan(pi/2 s))")
    gamma_w: float = doc(5.0, "write sharpness: weights softmax(gamma_w tan(pi/2 c))")
    usage: bool = doc(True, "usage damping of the write weights")
    translation: bool = doc(True, "translation-invariant read (circular correlation by FFT); off: cosine read")
    online_write: bool = doc(
        True, "write each frame after reading it (losing interest); off: the memory only changes by fleet maps"
    )
    patch: int = doc(
        1,
        "side of the code-map tiles the memory keys on (divides 12; cubes are C x patch x patch); 12 = one whole-map key per frame, as the issue has it",
    )
    write_rate: float = doc(
        0.3, "in (0, 1]: each cube moves rate x the batch mean of w (key - cube) per written frame (1 = the anchor)"
    )
    level_cells: int = doc(
        0,
        "0: a frame's level is 1 - cos(code, read) averaged over the whole code map (the issue's); k > 0: over the k most unlike of its 144 positions",
    )
    memory_path: str = doc(
        "",
        "lookout interest starts from this calibrated short-term memory and its threshold ('' = ~/.cache/lookout/interest_memory.pt, made by lookout prepare --task tunnels; 'empty' = an empty memory, with interest.threshold)",
    )
    threshold: float = doc(
        0.0,
        "a frame is flagged interesting when its smoothed level is >= this (0 = the memory file's calibrated threshold)",
    )
    smoothing: float = doc(0.6, "weight of the newest level in the smoothed level (exponential moving average)")
    fleet_writes: int = doc(
        10, "times a fleet 'uninteresting' feature map is written into the memory (at write rate 1)"
    )
    max_map_bytes: int = doc(1 << 20, "fleet feature-map messages larger than this are rejected unread")
    ae_frames: int = doc(
        3000, "lookout prepare: frames rendered from the seek / line_tracking / obstacle_avoidance scenes"
    )
    ae_steps: int = doc(1500, "lookout prepare: autoencoder training steps (batch 32)")
    min_pixels: int = doc(
        200,
        "tunnels ground truth: an event is visible from the first frame with at least this many of its pixels in view (segmentation buffer)",
    )
    tunnels_cache: str = doc("", "rendered tunnel sequences ('' = ~/.cache/lookout/tunnels)")
    top_k: int = doc(8, "lookout interest: thumbnails of the k most interesting frames kept in the rerun recording")


@dataclass
class SecurityConfig:
    """Who may say what (docs/security.md): Zenoh TLS with client certificates and access control, and the bounds receivers put on values that decode."""

    secrets_dir: str = doc(
        "",
        "credentials made by `lookout secrets init DIR` (CA, per-role certificates); '' = no authentication",
    )
    identity: str = doc(
        "",
        "the role whose certificate this process presents ('' = the command's own: learner, actor<K>, supervisor, pilot, bridge, operator, ...)",
    )
    insecure: bool = doc(
        False, "allow a router to listen beyond loopback without authentication (never on a shared network)"
    )
    max_seq_jump: int = doc(
        100_000, "learner: a batch whose seq is this far past the next expected one is rejected (seq_jump)"
    )
    max_version_jump: int = doc(
        1_000_000, "actor: weights whose version is this far past the current ones are rejected; learner: stats alike"
    )
    max_env_steps_per_stats: int = doc(
        1_000_000, "learner: an actor's env_steps may grow by at most this much from one stats message to the next"
    )
    max_abs_reward: float = doc(100.0, "learner: batches holding an n-step reward beyond +-this are rejected (range)")
    max_priority: float = doc(1e3, "learner: batches holding an initial priority above this are rejected (range)")


@dataclass
class ActiveConfig:
    """Task active_objects (envs/active_objects, docs/active-objects.md): where to move and point the depth camera for 100 steps so a detector fine-tuned on what was collected detects better."""

    dataset_seed: int = doc(0, "seed of the 7 generated homes (and everything lookout prepare builds from them)")
    cache_dir: str = doc("", "homes, detectors, features and view tables ('' = ~/.cache/lookout/active_objects)")
    split: int = doc(
        1, "Table I split 1-4: which 4 homes pre-train the detector, which 2 train the policy, which 1 tests"
    )
    home: int = doc(0, "the home episodes run in (0 = the split's training homes, alternating by reset seed)")
    grid_step: float = doc(0.5, "metres between free-floor grid nodes")
    points_per_view: int = doc(1024, "points per view after farthest-point sampling")
    window: int = doc(4, "k: point-cloud frames in the sliding window (tokens of the transformer)")
    seen_bits: bool = doc(
        True,
        "tokens carry which views were collected (per move, its target node's share; per yaw, this node's); off: the paper's state, which cannot tell a new view from a repeat",
    )
    frontier_bits: bool = doc(
        True,
        "tokens carry, per move, how many moves its target node is from the nearest node with no view collected (the robot's own map and record, as max_distance uses them); off: zero",
    )
    relative_yaw: bool = doc(
        True,
        "the angle action a_a turns the camera a_a x 45 degrees from the heading of the move (from the current yaw for stay and for a blocked move, executed as stay), and a token's 8 yaw bits are taken from its own yaw; off: a_a is the absolute yaw, and learned policies kept to 2-3 compass yaws that held furniture in their training homes (docs/active-objects.md)",
    )
    episode_steps: int = doc(100, "steps per collection episode")
    reward: str = doc(
        "proposed",
        "proposed (eqs. 3-6), semantic_curiosity (Chaplot et al. 2020) or divergency_3d (stand-in for R3ED's 3D divergency)",
    )
    lambda_k: float = doc(
        1.0,
        "eq. 3 weight of the number of detectable objects (0.1 taught a policy to stay put: docs/active-objects.md)",
    )
    lambda_e: float = doc(
        5.0, "eq. 4 weight of the class-entropy increase (chosen on the training homes: docs/active-objects.md)"
    )
    lambda_p: float = doc(
        0.0,
        "eq. 5 weight of the V_1 / V_2 agreement penalty (0: it lowered mAP at every weighting tried on the training homes)",
    )
    score_threshold: float = doc(0.3, "detections below this class score are dropped before matching (eq. 5)")
    d_model: int = doc(128, "transformer width")
    heads: int = doc(4, "attention heads")
    layers: int = doc(2, "transformer encoder layers")
    context: bool = doc(True, "window + transformer; off: the current view only (ablation w/o context)")
    dueling: bool = doc(True, "factored dueling head (eq. 2); off: a plain 72-way head (ablation w/o dueling)")
    action_inputs: bool = doc(
        True,
        "eq. 2's advantage branches score each action from the state plus that action's own bytes (one-hot; a position's collected share, frontier distance and feasibility; a yaw's collected bit), one set of weights over the 9 positions and one over the 8 yaws; off: one FC output per action",
    )


#: learner.algorithm "auto" -> the algorithm of the task (any task not named here: double_dqn)
TASK_ALGORITHM: dict[str, str] = {
    "victim_search": "guided_q",
    "vision_line": "tabular_q",
    "vision_obstacle": "tabular_q",
    "active_objects": "active_dueling",
}


#: env.task -> the sections of its own settings (every task also reads env and robot)
TASK_SECTIONS: dict[str, tuple[str, ...]] = {
    "seek": ("seek",),
    "line_tracking": ("nav",),
    "obstacle_avoidance": ("nav",),
    "vision_line": ("nav", "vision"),
    "vision_obstacle": ("nav", "vision"),
    "victim_search": ("victim",),
    "routes": ("routes", "sdm"),
    "active_objects": ("active",),
}
#: learner.algorithm -> the sections of its own settings (every algorithm also reads learner)
ALGORITHM_SECTIONS: dict[str, tuple[str, ...]] = {
    "trimmed": ("trimmed",),
    "clipped_double_q": ("trimmed",),
    "tabular_q": ("tabular",),
    "guided_q": ("guided", "trimmed"),
}


def selected_sections(cfg: Config) -> tuple[str, ...]:
    """The task and algorithm sections that cfg.env.task and cfg.learner.algorithm select."""
    return TASK_SECTIONS.get(cfg.env.task, ()) + ALGORITHM_SECTIONS.get(algorithm_of(cfg), ())


def algorithm_of(cfg: Config) -> str:
    """cfg.learner.algorithm with 'auto' resolved from cfg.env.task."""
    a = cfg.learner.algorithm
    return TASK_ALGORITHM.get(cfg.env.task, "double_dqn") if a == "auto" else a


@dataclass
class Config:
    run: RunConfig = field(default_factory=RunConfig, metadata={"doc": "the run"})
    transport: TransportConfig = field(default_factory=TransportConfig, metadata={"doc": "Zenoh transport"})
    env: EnvConfig = field(
        default_factory=EnvConfig,
        metadata={"doc": "the task and what every task shares: cameras, physics, episode length"},
    )
    net: NetConfig = field(default_factory=NetConfig, metadata={"doc": "network shapes"})
    actor: ActorConfig = field(default_factory=ActorConfig, metadata={"doc": "actor processes"})
    learner: LearnerConfig = field(default_factory=LearnerConfig, metadata={"doc": "the learner"})
    robot: RobotConfig = field(default_factory=RobotConfig, metadata={"doc": "robot constants and limits"})
    bridge: BridgeConfig = field(default_factory=BridgeConfig, metadata={"doc": "hardware bridge (Zenoh <-> CAN)"})
    deploy: DeployConfig = field(
        default_factory=DeployConfig, metadata={"doc": "the policy on the robot: pilot, camera, systemd units"}
    )
    seek: SeekConfig = field(default_factory=SeekConfig, metadata={"doc": "task seek"})
    nav: NavConfig = field(
        default_factory=NavConfig,
        metadata={"doc": "tasks line_tracking, obstacle_avoidance, vision_line, vision_obstacle"},
    )
    vision: VisionConfig = field(default_factory=VisionConfig, metadata={"doc": "tasks vision_line, vision_obstacle"})
    victim: VictimConfig = field(default_factory=VictimConfig, metadata={"doc": "task victim_search"})
    trimmed: TrimmedConfig = field(
        default_factory=TrimmedConfig, metadata={"doc": "algorithms trimmed, clipped_double_q (and guided.trimmed_mix)"}
    )
    tabular: TabularConfig = field(default_factory=TabularConfig, metadata={"doc": "algorithm tabular_q"})
    guided: GuidedConfig = field(default_factory=GuidedConfig, metadata={"doc": "algorithm guided_q"})
    routes: RoutesConfig = field(
        default_factory=RoutesConfig, metadata={"doc": "task routes (view-sequence navigation)"}
    )
    active: ActiveConfig = field(
        default_factory=ActiveConfig, metadata={"doc": "task active_objects (active object exploration)"}
    )
    sdm: SdmConfig = field(
        default_factory=SdmConfig,
        metadata={"doc": "view-sequence memory and navigator: lookout sdm teach|repeat, lookout eval sdm-nav"},
    )
    interest: InterestConfig = field(
        default_factory=InterestConfig,
        metadata={"doc": "interestingness memory: lookout interest, lookout eval interestingness"},
    )
    security: SecurityConfig = field(
        default_factory=SecurityConfig,
        metadata={"doc": "authentication, access control and receiver-side value bounds (docs/security.md)"},
    )

    # --- conversions ---
    def to_dict(self) -> dict[str, Any]:
        return {
            s.name: {
                k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(getattr(self, s.name)).items()
            }
            for s in dataclasses.fields(self)
        }

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_yaml())
        os.replace(tmp, path)

    def replace(self, **dotted: Any) -> Config:
        """A copy with ``section__field=value`` or ``{"section.field": value}`` overrides applied."""
        cfg = from_dict(self.to_dict())
        for k, v in dotted.items():
            set_value(cfg, k.replace("__", "."), v)
        return cfg

    def resolve_run_dir(self) -> Config:
        """Give an empty ``run.run_dir`` a fresh ``runs/<name>-<YYYYmmdd-HHMMSS>``."""
        if not self.run.run_dir:
            import time

            self.run.run_dir = f"runs/{self.run.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        return self

    def resolve_auto(self) -> Config:
        """Fill the 'auto' fields from the task and the run (idempotent; load() calls it)."""
        self.learner.algorithm = algorithm_of(self)
        a = self.actor
        if a.follow_expert_start < 0:
            a.follow_expert_start = 1.0 if self.learner.algorithm == "guided_q" else 0.0
        if a.follow_expert_steps <= 0:
            a.follow_expert_steps = (
                max(1, int(0.8 * self.run.env_steps / max(a.num_actors, 1))) if self.run.env_steps > 0 else 50_000
            )
        return self

    def validate(self) -> Config:
        """Raise ConfigError on values that parse but make no sense."""
        checks = [
            (self.actor.num_actors >= 0, "actor.num_actors must be >= 0"),
            (self.actor.envs_per_actor >= 1, "actor.envs_per_actor must be >= 1"),
            (self.actor.n_step >= 1, "actor.n_step must be >= 1"),
            (self.actor.publish_batch >= 1, "actor.publish_batch must be >= 1"),
            (0.0 <= self.actor.eps_base <= 1.0, "actor.eps_base must be in [0, 1]"),
            (0.0 < self.learner.gamma <= 1.0, "learner.gamma must be in (0, 1]"),
            (self.learner.batch_size >= 1, "learner.batch_size must be >= 1"),
            (self.learner.replay_capacity >= self.learner.batch_size, "learner.replay_capacity must be >= batch_size"),
            (self.learner.samples_per_insert > 0, "learner.samples_per_insert must be > 0"),
            (self.learner.publish_interval >= 1, "learner.publish_interval must be >= 1"),
            (self.learner.rate_limit in ("none", "hold"), "learner.rate_limit must be 'none' or 'hold'"),
            (self.learner.rate_error_buffer >= 0, "learner.rate_error_buffer must be >= 0"),
            (self.trimmed.candidates >= 1, "trimmed.candidates must be >= 1"),
            (self.env.width >= 8 and self.env.height >= 8, "env.width and env.height must be >= 8"),
            (0.0 <= self.nav.corridor_min_corner_deg <= 90.0, "nav.corridor_min_corner_deg must be in [0, 90]"),
            (self.env.episode_steps >= 0, "env.episode_steps must be >= 0"),
            (self.run.env_steps >= 0, "run.env_steps must be >= 0"),
            (self.interest.patch in (1, 2, 3, 4, 6, 12), "interest.patch must divide the 12 x 12 code map"),
            (0.0 < self.interest.write_rate <= 1.0, "interest.write_rate must be in (0, 1]"),
            (0 <= self.interest.level_cells <= 144, "interest.level_cells must be in [0, 144] (0 = the whole map)"),
            (0.0 <= self.interest.threshold <= 2.0, "interest.threshold must be in [0, 2] (0 = the memory file's)"),
            (
                self.interest.memory_path != "empty" or self.interest.threshold > 0,
                "interest.memory_path=empty needs an interest.threshold > 0 (there is no calibrated one)",
            ),
            (0.0 < self.interest.smoothing <= 1.0, "interest.smoothing must be in (0, 1]"),
            (self.interest.fleet_writes >= 0, "interest.fleet_writes must be >= 0"),
            (0 <= self.sdm.teach_shift_px < 40, "sdm.teach_shift_px must be in [0, 40) (half the 80-px view)"),
            (0 <= self.sdm.read_shift_px < 40, "sdm.read_shift_px must be in [0, 40) (half the 80-px view)"),
            (self.routes.scenario in ROUTE_SCENARIOS, f"routes.scenario must be one of {', '.join(ROUTE_SCENARIOS)}"),
            (self.routes.split in ROUTE_SPLITS, f"routes.split must be one of {', '.join(ROUTE_SPLITS)}"),
            (self.routes.heading in ROUTE_HEADINGS, f"routes.heading must be one of {', '.join(ROUTE_HEADINGS)}"),
            (self.routes.start in ("L1", "L2"), "routes.start must be L1 or L2"),
            (self.learner.min_updates >= 0, "learner.min_updates must be >= 0"),
            (
                not self.learner.max_updates or self.learner.min_updates <= self.learner.max_updates,
                "learner.min_updates must be <= learner.max_updates",
            ),
            (
                self.transport.router_endpoint.startswith(("tcp/", "tls/", "udp/", "unixsock-stream/")),
                "transport.router_endpoint must be an explicit endpoint like tcp/127.0.0.1:7447",
            ),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(msg)
        return self


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}


def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(Config)
    return {name: hints[name] for name in SECTIONS}


def _parse(value: Any, typ: Any, where: str) -> Any:
    """Coerce ``value`` (from YAML, an env var or a flag) to the field type, or raise ConfigError."""
    origin = typing.get_origin(typ)
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where}: expected a boolean, got {value!r}")
    if typ is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        try:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
    if typ is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if typ is str:
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    if typ is tuple or origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.replace("(", "").replace(")", "").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return tuple(_parse(v, int, where) if not isinstance(v, float) else v for v in value)
    if isinstance(typ, types.UnionType) or origin is typing.Union:
        if value is None or value == "none":
            return None
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        return _parse(value, args[0], where)
    raise ConfigError(f"{where}: unsupported field type {typ!r}")


#: keys renamed when the task and algorithm settings got their own sections (old -> new). A stored
#: config (a run dir's config.yaml, a checkpoint) is read with them migrated; a flag or an environment
#: variable that names an old key is an error naming the new one.
RENAMED: dict[str, str] = {
    "env.pan_step_deg": "seek.pan_step_deg",
    "env.distractors": "seek.distractors",
    "env.nav_episode_steps": "env.episode_steps",
    "env.layout": "nav.layout",
    "env.corridor_min_corner_deg": "nav.corridor_min_corner_deg",
    "env.obs_channels": "nav.obs_channels",
    "env.control_period_s": "nav.control_period_s",
    **{
        f"env.vision_{k}": f"vision.{k}"
        for k in (
            "recognizer",
            "width",
            "height",
            "obstacle_fov_deg",
            "obstacle_tilt_deg",
            "obstacle_min_speed_mps",
            "line_states",
            "visual_states",
            "speed_states",
            "episode_log",
        )
    },
    "learner.trimmed_candidates": "trimmed.candidates",
    "learner.trimmed_use_target": "trimmed.use_target",
    "learner.tabular_lr": "tabular.lr",
    "learner.tabular_lr_decay_updates": "tabular.lr_decay_updates",
    "learner.tabular_lr_final": "tabular.lr_final",
    "victim.gain_net_path": "guided.gain_net_path",
    "victim.freeze_gain_updates": "guided.freeze_gain_updates",
    "victim.trimmed_mix": "guided.trimmed_mix",
}


def set_value(cfg: Config, dotted: str, value: Any) -> None:
    """Set ``section.field`` on cfg from a raw value, with type checking."""
    if dotted in RENAMED:
        raise ConfigError(f"config key {dotted!r} is now {RENAMED[dotted]!r}")
    section, _, name = dotted.partition(".")
    types_ = _section_types()
    if section not in types_ or not name:
        raise ConfigError(f"unknown config key {dotted!r} (sections: {', '.join(types_)})")
    sec = getattr(cfg, section)
    hints = typing.get_type_hints(type(sec))
    if name not in hints:
        known = ", ".join(f.name for f in dataclasses.fields(sec))
        raise ConfigError(f"unknown config key {dotted!r} (fields of {section}: {known})")
    setattr(sec, name, _parse(value, hints[name], dotted))


def from_dict(data: Mapping[str, Any] | None, base: Config | None = None) -> Config:
    """A config from a ``{section: {field: value}}`` mapping (YAML, a checkpoint); keys renamed since
    it was written (:data:`RENAMED`) are read under their new names."""
    cfg = base if base is not None else Config()
    env = dict((data or {}).get("env") or {})
    if "nav_episode_steps" in env:  # before: env.episode_steps was seek's, env.nav_episode_steps the robot tasks'
        nav = env.pop("nav_episode_steps")
        if env.get("task", EnvConfig.task) != "seek":
            env["episode_steps"] = nav
        data = {**(data or {}), "env": env}
    old: list[tuple[str, Any]] = []
    for section, values in (data or {}).items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"config section {section!r} must be a mapping")
        for name, value in values.items():
            key = f"{section}.{name}"
            if key in RENAMED:
                old.append((RENAMED[key], value))
            else:
                set_value(cfg, key, value)
    written = {f"{s}.{n}" for s, values in (data or {}).items() for n in values}
    for key, value in old:
        if key not in written:  # a file with both the old and the new key: the new one wins
            set_value(cfg, key, value)
    return cfg


def from_env(cfg: Config, environ: Mapping[str, str] | None = None) -> Config:
    """Apply ``LOOKOUT_<SECTION>__<FIELD>`` variables (compose passes config this way)."""
    environ = os.environ if environ is None else environ
    for key, value in environ.items():
        if key.startswith("LOOKOUT_") and "__" in key:
            section, _, name = key[len("LOOKOUT_") :].lower().partition("__")
            set_value(cfg, f"{section}.{name}", value)
    return cfg


def load(
    path: str | Path | None = None, overrides: list[str] | None = None, environ: Mapping[str, str] | None = None
) -> Config:
    """Defaults <- YAML file <- environment <- ``section.field=value`` overrides."""
    cfg = Config()
    if path:
        try:
            data = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError) as e:
            raise ConfigError(f"cannot read config {path}: {e}") from None
        from_dict(data, cfg)
    from_env(cfg, environ)
    for item in overrides or []:
        apply_override(cfg, item)
    return cfg.resolve_auto().validate()


def apply_override(cfg: Config, item: str) -> None:
    """Apply one ``section.field=value`` override (``--set``): the value is YAML (``true``, ``[16, 32]``),
    except for a string field, which takes the text as written (a robot id ``007`` stays ``007``)."""
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep:
        raise ConfigError(f"override {item!r} must look like section.field=value")
    section, _, name = key.partition(".")
    sec = getattr(cfg, section, None) if section in SECTIONS else None
    typ = typing.get_type_hints(type(sec)).get(name) if sec is not None else None
    if typ is str or not value.strip():
        set_value(cfg, key, value)
        return
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError as e:
        raise ConfigError(f"override {item!r}: {e}") from None
    set_value(cfg, key, parsed)


def describe() -> str:
    """Every field with its type, default and doc (``lookout config --doc``)."""
    lines = [
        "# shared sections: run transport env net actor learner robot bridge deploy; a task's own settings are",
        "# in the sections env.task selects, an algorithm's in those learner.algorithm selects:",
        "#   " + ", ".join(f"{t} -> {'+'.join(s)}" for t, s in TASK_SECTIONS.items()),
        "#   " + ", ".join(f"{a} -> {'+'.join(s)}" for a, s in ALGORITHM_SECTIONS.items()),
        "# set any field with --set section.field=value or LOOKOUT_<SECTION>__<FIELD>=value",
    ]
    for sec in dataclasses.fields(Config):
        lines.append(f"{sec.name}:  # {sec.metadata.get('doc', '')}")
        for f in dataclasses.fields(sec.default_factory()):  # type: ignore[misc,operator]  # sections have factories
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            lines.append(f"  {f.name}: {default!r}  # {f.metadata.get('doc', '')}")
    return "\n".join(lines)
