"""``lookout train``: start a Zenoh router, the learner and N actors as child processes on
loopback, supervise them, show progress, and stop when the learner ends the run.

- A crashed actor is restarted with the same id; it queries the learner's current weights at
  start. A crashed learner is restarted with ``--resume`` from its latest checkpoint; a crashed
  router is restarted (clients reconnect).
- Ctrl-C (SIGINT) or SIGTERM stops everything: the learner drains, checkpoints and writes
  summary.json; actors publish their final stats.
- Children get ``LOOKOUT_SUPERVISOR_PID`` so they stop by themselves if this process dies.

Child logs go to ``<run_dir>/logs/<name>.log``. This module starts processes by name only
(``python -m lookout.cli <role>``, through lookout.procs), so it imports nothing outside ``lookout``.
The router may listen on port 0 (``--router tcp/127.0.0.1:0``): it reports the port it got, which
the learner and actors are then given (config.yaml) and which is left in
``<run_dir>/router.endpoint`` for clients from outside (lookout.procs explains why).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from lookout import auth, codec, keys
from lookout.config import Config
from lookout.lifecycle import RUN_ENDED_FILE, SUPERVISED_ENV, Every, StopFlag
from lookout.messages import LearnerStats
from lookout.procs import ROUTER_ENDPOINT_FILE, Child, Group, lookout_argv, port_is_free, wait_for_endpoint
from lookout.transport import Latest, ZenohBus

log = logging.getLogger("lookout.train")

MAX_RESTARTS = 50


def progress_line(s: LearnerStats | None, t0: float) -> str:
    if s is None:
        return f"[{time.monotonic() - t0:6.0f}s] waiting for the learner..."
    ret = "-" if s.return_mean is None else f"{s.return_mean:6.2f}"
    return (
        f"[{time.monotonic() - t0:6.0f}s] env {s.env_steps:>8d} ({s.env_steps_per_s:6.0f}/s) | "
        f"updates {s.updates:>7d} ({s.updates_per_s:5.1f}/s) | return {ret} | policy v{s.policy_version} | "
        f"replay {s.replay_size} | rejected {s.transitions_rejected} | restarts {s.actor_restarts}"
    )


class Supervisor:
    def __init__(self, cfg: Config, config_path: Path):
        self.cfg, self.config_path = cfg, config_path
        self.run_dir = Path(cfg.run.run_dir)
        # children run exactly the resolved config.yaml: LOOKOUT_<SECTION>__<FIELD> variables were
        # applied once, here, and must not override the flags that overrode them
        env: dict[str, str | None] = {k: None for k in os.environ if k.startswith("LOOKOUT_") and "__" in k}
        env[SUPERVISED_ENV] = str(os.getpid())
        self.group = Group(self.run_dir / "logs", env)
        conf = ["--config", str(config_path)]
        self.endpoint_file = self.run_dir / ROUTER_ENDPOINT_FILE

        def child(name: str, *argv: str) -> Child:
            return self.group.add(
                Child(name, lookout_argv(*argv, *conf), self.group.log_dir / f"{name}.log", self.group.env)
            )

        self.router = child("router", "router", "--ready-file", str(self.endpoint_file))
        self.learner = child("learner", "learner")
        self.actors = [child(f"actor{k}", "actor", "--id", str(k)) for k in range(cfg.actor.num_actors)]
        self.prep = child("prepare", "prepare")
        self.stop = StopFlag()
        self.stats_rejected = 0

    def prepare(self) -> bool:
        """Run ``lookout prepare`` (what the task needs once, e.g. the victim-search segmentation
        models on first use) before any actor starts; False when it failed or Ctrl-C came first."""
        self.prep.start()
        told = False
        t0 = time.monotonic()
        while (rc := self.prep.poll()) is None:
            if self.stop.wait(0.5):
                self.prep.stop()
                return False
            if not told and time.monotonic() - t0 > 3.0:
                told = True
                print(
                    f"preparing {self.cfg.env.task} (first run on this machine: training its models, a few "
                    f"minutes; log {self.prep.log_path})",
                    flush=True,
                )
        if rc != 0:
            print(f"lookout prepare failed with {rc}; see {self.prep.log_path}", flush=True)
            return False
        return True

    def restart(self, child: Child, rc: int, extra: Sequence[str] = ()) -> None:
        child.restarts += 1
        if child.restarts > MAX_RESTARTS:
            raise RuntimeError(f"{child.name} crashed {child.restarts} times; giving up (see {child.log_path})")
        print(
            f"\n{child.name} exited with {rc}; restarting (restart {child.restarts}, log {child.log_path})", flush=True
        )
        child.start(extra)

    def run(self) -> int:
        with self.group:  # whatever happens, no child outlives the supervisor
            return self._run()

    def start_router(self) -> str:
        """Start the router; once it listens, the endpoint it listens on (port 0: the port it got,
        then written into config.yaml for the learner and actors, and kept for its restarts)."""
        self.endpoint_file.unlink(missing_ok=True)
        self.router.start()
        endpoint = wait_for_endpoint(self.endpoint_file, self.router, self.cfg.transport.connect_timeout_s)
        if endpoint != self.cfg.transport.router_endpoint:
            self.cfg.transport.router_endpoint = endpoint
            self.cfg.save(self.config_path)
            self.router.argv += ["--router", endpoint]  # a restarted router binds the same port
        return endpoint

    def _run(self) -> int:
        if not self.prepare():
            return 1
        t0 = time.monotonic()
        (self.run_dir / RUN_ENDED_FILE).unlink(missing_ok=True)  # a resumed run has not ended
        endpoint = self.start_router()
        print(f"router {endpoint}: {auth.check_listen(endpoint)}", flush=True)
        bus = ZenohBus(endpoint, self.cfg.transport.connect_timeout_s)
        latest_stats = Latest()
        bus.subscribe(keys.learner_stats(self.cfg.run.name), latest_stats)
        self.learner.start()
        for a in self.actors:
            a.start()
        stats: LearnerStats | None = None
        tty = sys.stdout.isatty()
        show = Every(1.0 if tty else 10.0, start_due=True)
        learner_rc: int | None = None
        try:
            while not self.stop:
                # --- supervise ---
                if self.stop.wait(0.2):
                    break
                rc = self.router.poll()
                if rc is not None:
                    self.restart(self.router, rc)
                learner_rc = self.learner.poll()
                if learner_rc == 0:
                    break  # the learner ended the run (env_steps reached) and wrote its summary
                if learner_rc is not None:
                    self.restart(self.learner, learner_rc, ["--resume"])
                    learner_rc = None
                for a in self.actors:
                    rc = a.poll()
                    # exit 0 is the end of the run only once the learner said so in the run dir; a
                    # forged or stray Control(stop) must not leave the run without actors
                    if rc is not None and (rc != 0 or not (self.run_dir / RUN_ENDED_FILE).exists()):
                        self.restart(a, rc)
                # --- progress ---
                item = latest_stats.take()
                if item is not None:
                    stats = self.read_stats(item[1], stats)
                if show():
                    try:
                        line = progress_line(stats, t0)
                    except Exception:  # stats that decode but do not format: shown as missing
                        line = progress_line(None, t0)
                    print(("\r" if tty else "") + line, end="" if tty else "\n", flush=True)
        finally:
            print(flush=True)
            self.shutdown(learner_rc)
            bus.close()
        return self.report(learner_rc)

    def read_stats(self, data: bytes, last: LearnerStats | None) -> LearnerStats | None:
        """The learner's stats for the progress line; a message that fails to decode (or whose
        handling raises anything) is counted and dropped, never fatal to the run."""
        try:
            return codec.decode(data, LearnerStats, max_bytes=self.cfg.transport.max_stats_bytes)
        except Exception as e:
            self.stats_rejected += 1
            if self.stats_rejected <= 10 or self.stats_rejected % 100 == 0:
                log.warning("dropped learner stats (%d so far): %s", self.stats_rejected, e)
            return last

    def shutdown(self, learner_rc: int | None) -> None:
        if learner_rc is None:  # we are stopping the run: the learner drains and checkpoints
            for c in [*self.actors, self.learner]:
                c.send_signal(signal.SIGINT)
            if self.learner.wait(120.0) is None:
                print("learner did not stop within 120 s; killing it", flush=True)
        for c in [*self.actors, self.learner]:
            if c.wait(10.0) is None:
                c.stop()
        self.router.stop()

    def report(self, learner_rc: int | None) -> int:
        path = self.run_dir / "summary.json"
        if not path.exists():
            print(f"no summary was written; see {self.run_dir / 'logs'}", flush=True)
            return 1
        summary = json.loads(path.read_text())
        print("summary (" + str(path) + "):")
        for k in (
            "env_steps",
            "transitions_published",
            "transitions_accepted",
            "transitions_rejected",
            "updates",
            "policy_version",
            "actor_restarts",
            "wall_seconds",
            "final_return_mean",
        ):
            print(f"  {k:24s} {summary.get(k)}")
        return 0 if learner_rc in (0, None) else 1


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    _, cfg = parse_config("train", argv)
    setup_logging("train")
    if cfg.run.resume and not cfg.run.run_dir:
        print("lookout train: --resume needs the --run-dir of the run to continue", file=sys.stderr)
        return 2
    run_dir = Path(cfg.resolve_run_dir().run.run_dir)
    endpoint = cfg.transport.router_endpoint
    try:
        auth.check_listen(endpoint)
        if cfg.security.secrets_dir:
            auth.identities(cfg.security.secrets_dir)
            missing = [
                i
                for i in ["supervisor", "learner", *(auth.actor_identity(k) for k in range(cfg.actor.num_actors))]
                if i not in auth.identities(cfg.security.secrets_dir)
            ]
            if missing:
                raise FileNotFoundError(
                    f"{cfg.security.secrets_dir} has no certificates for {', '.join(missing)} "
                    f"(lookout secrets init {cfg.security.secrets_dir} --actors {cfg.actor.num_actors})"
                )
    except (auth.InsecureListen, FileNotFoundError) as e:
        print(f"lookout train: {e}", file=sys.stderr)
        return 2
    if not port_is_free(endpoint):
        print(
            f"lookout train: {endpoint} is already in use (another run?); pass --router "
            f"tcp/127.0.0.1:<free port>, or tcp/127.0.0.1:0 for one the kernel picks",
            file=sys.stderr,
        )
        return 2
    if not cfg.run.resume and (run_dir / "checkpoints" / "LATEST").exists():
        print(
            f"lookout train: {run_dir} already holds a run; pass --resume to continue it or choose another --run-dir",
            file=sys.stderr,
        )
        return 2
    config_path = run_dir / "config.yaml"
    cfg.save(config_path)
    try:
        return Supervisor(cfg, config_path).run()
    except (ConnectionError, TimeoutError, RuntimeError) as e:
        print(f"lookout train: {e}", file=sys.stderr)
        return 1
