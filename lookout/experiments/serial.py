"""Serial mode (Sample Factory / Acme): the actor loops and the learner loop in one process over
an in-process bus, stepping in turn. For unit tests and debugging (``lookout train --serial``);
the process tests run the real entry points."""

from __future__ import annotations

from lookout.actors.loop import Actor
from lookout.config import Config
from lookout.learner.loop import Learner
from lookout.lifecycle import Every
from lookout.transport import LocalBus


def run_serial(cfg: Config, max_iterations: int = 1_000_000, learner_steps_per_iteration: int = 1) -> Learner:
    """Run until the learner ends the run (``run.env_steps`` / ``learner.max_updates``) or
    ``max_iterations``; returns the learner after its final checkpoint and summary."""
    # The replay's prefetch thread draws the next batch while an update runs; whether that draw
    # lands before or after the next insert depends on how long the update took, so with it a
    # short update (no_context's MLP) trained a different policy on a loaded machine.
    cfg = cfg.replace(**{"learner.prefetch": False})
    bus = LocalBus()
    learner = Learner(cfg, bus)
    learner.idle_sleep_s = 0.0  # the actors step in this thread: waiting would only stall them
    # One thread steps everything, so nothing may depend on the clock, or a run's length (and
    # with it the policy) depends on the machine's speed: the actors report their env steps after
    # every step, so the learner ends the run at the same step every time (not up to
    # run.stats_interval_s late), and a learner in the same thread is never absent.
    actor_cfg = cfg.replace(**{"actor.learner_absent_s": 0.0})
    actors = [Actor(actor_cfg, k, bus) for k in range(cfg.actor.num_actors)]
    for a in actors:
        a.stats_due = Every.always()
    learner.run_complete = False
    for _ in range(max_iterations):
        for a in actors:
            a.step()
        for _ in range(learner_steps_per_iteration):
            learner.step()
        if learner.stop:
            break
    for a in actors:
        a.close()
    learner.finish(drain_timeout_s=1.0)
    return learner
