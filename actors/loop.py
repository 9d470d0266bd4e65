"""The actor process: step E environments, act epsilon-greedily with a local copy of the
network, form n-step transitions, publish them, apply weights when they arrive.

Reads:  keys.weights (WeightsUpdate), keys.weights_latest (query at start), keys.control (stop),
        keys.credit (Credit, learner.rate_limit=hold)
Writes: keys.transitions(run, K) (TransitionBatch), keys.actor_stats(run, K) (ActorStats)

With learner.rate_limit=none the actor does not wait for the learner while it is there: weights are
applied when present, and batches wait in a bounded backlog when no learner subscribes; after
actor.learner_absent_s without the learner's stats or weights it stops stepping until they come
back (a run without its learner would overshoot env_steps on transitions nobody trains on). With
hold it steps its envs only while the learner's newest Credit lets it publish its next batch; while
it waits it still applies weights, sends stats and obeys control, so a learner that restarts (and
hears its stats) releases it.
"""

from __future__ import annotations

import logging
import os
import random
import time
from collections.abc import Sequence

import numpy as np
import torch

from lookout import codec, keys
from lookout.actors.nstep import NStep, apex_epsilons
from lookout.actors.publisher import BatchPublisher
from lookout.config import Config
from lookout.envs.registry import make_env
from lookout.lifecycle import Every, StopFlag
from lookout.messages import ActorStats, Control, Credit, WeightsUpdate
from lookout.networks import build_policy
from lookout.transport import Bus, Inbox, Latest

log = logging.getLogger(__name__)


def thumbnail(obs: np.ndarray) -> np.ndarray:
    """An (H, W, 3) uint8 picture of a channels-first observation (gray is repeated)."""
    rgb = obs[:3] if obs.shape[0] >= 3 else np.repeat(obs[:1], 3, axis=0)
    return np.ascontiguousarray(rgb.transpose(1, 2, 0))


class Actor:
    def __init__(self, cfg: Config, actor_id: int, bus: Bus, stop: StopFlag | None = None):
        torch.set_num_threads(1)
        self.cfg, self.id, self.bus = cfg, actor_id, bus
        self.stop = stop if stop is not None else StopFlag(install_signals=False)
        self.incarnation = random.SystemRandom().getrandbits(62)
        run, E = cfg.run.name, cfg.actor.envs_per_actor

        # --- environments and exploration ---
        self.envs = [make_env(cfg) for _ in range(E)]
        self.obs_shape = tuple(self.envs[0].observation_space.shape)
        self.num_actions = int(self.envs[0].action_space.n)
        slots = apex_epsilons(max(cfg.actor.num_actors, actor_id + 1) * E, cfg.actor.eps_base, cfg.actor.eps_alpha)
        self.epsilon = slots[actor_id * E : (actor_id + 1) * E]
        self.rng = np.random.default_rng(cfg.run.seed + 1000 * actor_id + 7)
        self.nstep = [NStep(cfg.actor.n_step, cfg.learner.gamma) for _ in range(E)]
        self.awaiting: list[list] = [[] for _ in range(E)]  # per env: transitions ending in its current obs
        self.policy = build_policy(cfg, self.obs_shape, self.num_actions).eval()
        self.policy_version = -1

        # --- wiring ---
        self.obs, self.info, self.obs_id = [], [], []
        self.next_frame_id = 0  # every observation gets an id: frames go on the wire once
        for j, env in enumerate(self.envs):
            o, i = env.reset(seed=cfg.run.seed + 1000 * actor_id + j)
            self.obs.append(o)
            self.info.append(i)
            self.obs_id.append(self.new_frame_id())
        # envs that supply planner targets (info["guide"], guided Q-learning) get guide columns
        guides = self.num_actions if "guide" in self.info[0] else 0
        self.out = BatchPublisher(
            bus.publisher(keys.transitions(run, actor_id)),
            actor_id,
            self.incarnation,
            cfg.actor.publish_batch,
            cfg.actor.backlog_batches,
            guides,
        )
        self.stats_pub = bus.publisher(keys.actor_stats(run, actor_id))
        self.weights_in = Latest()
        bus.subscribe(keys.weights(run), self.weights_in)
        self.control_in = Inbox()
        self.control_rejected = 0
        bus.subscribe(keys.control(run), self.control_in)
        bus.request(keys.weights_latest(run), self.weights_in)  # current weights for a (re)started actor
        self.holding = cfg.learner.rate_limit == "hold"
        self.credit_in = Latest()
        if self.holding:
            bus.subscribe(keys.credit(run), self.credit_in)
        self.credit_seq = 0  # batches with seq below this may be published (hold)
        self.credit_rejected = 0
        self.credit_wait_s = 0.0
        # the learner's stats (every run.stats_interval_s) tell that it is there: without it for
        # actor.learner_absent_s the actor stops stepping, so a run whose learner is gone (stopped,
        # crash-looping) does not overshoot its env_steps with transitions nobody trains on
        self.learner_in = Latest()
        bus.subscribe(keys.learner_stats(run), self.learner_in)
        self.learner_seen = time.monotonic()
        self.learner_gone = False
        self.learner_wait_s = 0.0

        # --- counters ---
        self.env_steps = self.episodes = self.weights_rejected = 0
        self.returns: list[float] = []
        self.ep_return = np.zeros(E)
        self._steps_at_stats, self._time_at_stats = 0, time.monotonic()
        self.stats_due = Every(cfg.run.stats_interval_s, start_due=True)
        self.frame_due = Every(cfg.actor.frame_interval_s, start_due=True)

    # --- machinery ---
    def apply_weights(self) -> None:
        item = self.weights_in.take()
        if item is None:
            return
        try:
            msg = codec.decode(item[1], WeightsUpdate, max_bytes=self.cfg.transport.max_weights_bytes)
            if msg.version <= self.policy_version:
                return
            jump = self.cfg.security.max_version_jump
            if self.policy_version >= 0 and msg.version - self.policy_version > jump:
                raise codec.DecodeError("version_jump", f"version {msg.version} > {self.policy_version} + {jump}")
            self.policy.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in msg.tensors.items()}, strict=True)
            self.policy_version = msg.version
            self.learner_seen = time.monotonic()
        except Exception as e:  # undecodable, out of bounds, or not this policy's tensors: dropped, counted
            self.weights_rejected += 1
            log.warning("actor %d rejected a weights update: %s", self.id, e)

    def take_credit(self) -> None:
        """The newest Credit's grant for this incarnation replaces the one before (a restarted
        learner may grant less than the one it replaces); no row for it means no grant yet."""
        item = self.credit_in.take()
        if item is None:
            return
        try:
            msg = codec.decode(item[1], Credit, max_bytes=self.cfg.transport.max_stats_bytes)
        except codec.DecodeError as e:
            self.credit_rejected += 1
            log.warning("actor %d ignored a bad credit message: %s", self.id, e)
            return
        g = msg.grants
        mine = g[(g[:, 0] == self.id) & (g[:, 1] == self.incarnation)]
        self.credit_seq = int(mine[0, 2]) if len(mine) else self.out.seq

    def may_step(self) -> bool:
        """rate_limit=hold: the batch being filled may go out (its seq is below the grant)."""
        if not self.holding:
            return True
        self.take_credit()
        return self.out.seq < self.credit_seq

    def learner_absent(self) -> bool:
        """No stats or weights from the learner for actor.learner_absent_s (logged when it goes
        and when it is back)."""
        limit = self.cfg.actor.learner_absent_s
        if limit <= 0:
            return False
        now = time.monotonic()
        if self.learner_in.take() is not None:
            self.learner_seen = now
        gone = now - self.learner_seen > limit
        if gone != self.learner_gone:
            self.learner_gone = gone
            if gone:
                log.warning("actor %d: no learner for %.1f s; not stepping until it is back", self.id, limit)
            else:
                log.info("actor %d: the learner is back (%.0f s waited in all); stepping", self.id, self.learner_wait_s)
        return gone

    def new_frame_id(self) -> int:
        self.next_frame_id += 1
        return self.next_frame_id - 1

    def q_values(self, observations: list[np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            return self.policy(torch.from_numpy(np.stack(observations))).numpy()

    def score(self, j: int, bootstrap: float) -> None:
        """Env j's transitions waiting for max Q of its current observation get their priority."""
        self.out.add([t.with_priority(bootstrap) for t in self.awaiting[j]])
        self.awaiting[j] = []

    def act(self) -> tuple[np.ndarray, np.ndarray]:
        """Actions for every env, and the Q-values they came from. The same forward pass gives the
        bootstrap value of the transitions that ended in these observations (no second pass)."""
        q = self.q_values(self.obs)
        for j in range(len(self.envs)):
            if self.awaiting[j]:
                self.score(j, float(q[j].max()))
        greedy = q.argmax(axis=1)
        explore = self.rng.random(len(self.envs)) < self.epsilon
        actions = np.where(explore, self.rng.integers(0, self.num_actions, len(self.envs)), greedy)
        p = self.follow_expert_p()
        for j, info in enumerate(self.info):  # guided Q: follow the privileged planner with probability p
            if p > 0 and "expert_action" in info and self.rng.random() < p:
                actions[j] = int(info["expert_action"])
        return actions, q

    def follow_expert_p(self) -> float:
        """Linear decay from actor.follow_expert_start to 0 over actor.follow_expert_steps env steps."""
        a = self.cfg.actor
        if a.follow_expert_start <= 0:
            return 0.0
        return a.follow_expert_start * max(0.0, 1.0 - self.env_steps / max(a.follow_expert_steps, 1))

    def publish_stats(self, final: bool = False) -> None:
        now = time.monotonic()
        rate = (self.env_steps - self._steps_at_stats) / max(now - self._time_at_stats, 1e-6)
        self._steps_at_stats, self._time_at_stats = self.env_steps, now
        frame = thumbnail(self.obs[0]) if self.frame_due() else None
        returns = np.array(self.returns, dtype=np.float32)
        self.returns.clear()
        self.stats_pub.put(
            codec.encode(
                ActorStats(
                    actor_id=self.id,
                    incarnation=self.incarnation,
                    pid=os.getpid(),
                    env_steps=self.env_steps,
                    episodes=self.episodes,
                    transitions_published=self.out.transitions_published,
                    batches_published=self.out.seq,
                    transitions_dropped=self.out.transitions_dropped,
                    credit_wait_s=self.credit_wait_s,
                    policy_version=self.policy_version,
                    weights_rejected=self.weights_rejected,
                    steps_per_s=rate,
                    return_mean=float(returns.mean()) if len(returns) else None,
                    final=final,
                    episode_returns=returns,
                    frame=frame,
                )
            )
        )

    def publish_batch(self) -> None:
        self.out.publish(self.out.make_batch(self.policy_version))

    def wait_for_learner(self) -> None:
        """At start only: wait (up to actor.startup_wait_s) for the learner's weights, so the first
        batches are not lost. Weights, not just any subscriber: a monitoring client on the
        transitions key must not make the actor publish into a run that has no learner yet."""
        deadline = time.monotonic() + self.cfg.actor.startup_wait_s
        next_query = time.monotonic() + 1.0  # the constructor already asked once
        while not self.stop and time.monotonic() < deadline:
            self.apply_weights()
            if self.policy_version >= 0 and self.out.pub.has_subscribers():
                return
            if time.monotonic() >= next_query:
                self.bus.request(keys.weights_latest(self.cfg.run.name), self.weights_in)
                next_query = time.monotonic() + 1.0
            self.stop.wait(0.1)
        if not self.stop:
            log.warning(
                "actor %d: no learner after %.0f s; acting with its own weights, batches wait in the backlog",
                self.id,
                self.cfg.actor.startup_wait_s,
            )

    # --- the loop ---
    def step(self) -> None:
        # --- weights ---
        self.apply_weights()

        # --- wait, still reporting and obeying control: for a learner that is gone, or for
        # credit (rate_limit=hold) ---
        absent = self.learner_absent()
        if absent or not self.may_step():
            t = time.monotonic()
            self.stop.wait(0.005 if not absent else 0.05)
            if absent:
                self.learner_wait_s += time.monotonic() - t
            else:
                self.credit_wait_s += time.monotonic() - t
            self.out.flush()
            self.serve()
            return

        # --- act ---
        actions, q = self.act()

        # --- step environments, form n-step transitions (priorities once max Q(s') is known) ---
        truncated_ends: list[tuple[list, np.ndarray]] = []
        for j, env in enumerate(self.envs):
            a = int(actions[j])
            next_obs, reward, terminated, truncated, info = env.step(a)
            next_id = self.new_frame_id()
            self.env_steps += 1
            self.ep_return[j] += reward
            done = self.nstep[j].push(
                self.obs[j],
                a,
                float(reward),
                next_obs,
                bool(terminated),
                bool(truncated),
                self.info[j].get("guide"),
                float(q[j, a]),
                self.obs_id[j],
                next_id,
            )
            if terminated:
                self.out.add([t.with_priority(0.0) for t in done])
            elif truncated:
                truncated_ends.append((done, next_obs))
            else:
                self.awaiting[j] = done  # scored by the next act(), whose input is next_obs
            if terminated or truncated:
                self.episodes += 1
                self.returns.append(float(self.ep_return[j]))
                self.ep_return[j] = 0.0
                next_obs, info = env.reset()
                next_id = self.new_frame_id()
            self.obs[j], self.info[j], self.obs_id[j] = next_obs, info, next_id
        if truncated_ends:  # time limit: bootstrap from the last observation, which is never acted on
            boot = self.q_values([o for _, o in truncated_ends]).max(axis=1)
            for (done, _), v in zip(truncated_ends, boot):
                self.out.add([t.with_priority(float(v)) for t in done])

        # --- publish ---
        while self.out.ready():
            self.publish_batch()
        self.out.flush()

        self.serve()

    def serve(self) -> None:
        """Stats when due, and control messages."""
        if self.stats_due():
            self.publish_stats()
        for _, data in self.control_in.drain():
            try:
                msg = codec.decode(data, Control, max_bytes=self.cfg.transport.max_stats_bytes)
            except Exception as e:  # the backstop: no control message can crash the actor
                self.control_rejected += 1
                log.warning("actor %d ignored a bad control message: %s", self.id, e)
                continue
            if msg.command == "stop":
                self.stop.set(f"control: {msg.reason}")

    def run(self) -> None:
        self.wait_for_learner()
        throttle = self.cfg.actor.max_steps_per_s
        t0, n0 = time.monotonic(), self.env_steps
        while not self.stop:
            self.step()
            if throttle > 0:  # keep to max_steps_per_s (benchmarks, shared machines)
                ahead = (self.env_steps - n0) / throttle - (time.monotonic() - t0)
                if ahead > 0:
                    time.sleep(ahead)
        self.close()

    def close(self) -> None:
        """Publish what is pending (the partial batch too), then the final stats."""
        q = self.q_values(self.obs)
        for j in range(len(self.envs)):
            if self.awaiting[j]:
                self.score(j, float(q[j].max()))
        if self.out.pending:
            self.out.batch_size = len(self.out.pending)
            self.publish_batch()
        deadline = time.monotonic() + 5.0
        while self.out.backlog and time.monotonic() < deadline:
            self.out.flush()
            time.sleep(0.05)
        self.publish_stats(final=True)
        for env in self.envs:
            env.close()


def main(argv: Sequence[str]) -> int:
    from lookout import auth, replica
    from lookout.flags import parse_config, setup_logging
    from lookout.transport import ZenohBus

    args, cfg = parse_config(
        "actor",
        argv,
        lambda p: p.add_argument(
            "--id",
            type=replica.parse_id,
            required=True,
            help="actor id K (0-based), or 'auto': LOOKOUT_ACTOR_ID, else the lowest id free in the run dir (replicas)",
        ),
    )
    try:
        held = replica.resolve(args.id, cfg.run.run_dir)  # held for the life of this process
    except (ValueError, OSError) as e:
        raise SystemExit(f"lookout actor: {e}") from None
    args.id = held.actor_id
    auth.use("actor", cfg.security, args.id)  # actor-K's certificate, now that K is known
    setup_logging(f"actor{args.id}")
    if held.path is not None:
        log.info("--id auto: id %d, held in %s", args.id, held.path)
    stop = StopFlag()
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    try:
        actor = Actor(cfg, args.id, bus, stop)
        log.info(
            "actor %d (incarnation %x) with %d envs, epsilons %s",
            args.id,
            actor.incarnation,
            cfg.actor.envs_per_actor,
            np.round(actor.epsilon, 4).tolist(),
        )
        actor.run()  # the final stats are sent
        stop.stopped_cleanly()
    finally:
        time.sleep(0.2)  # let the final stats leave before the session closes
        bus.close()
    return 0
