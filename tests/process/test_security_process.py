"""Who may say what, with real processes: a router started with credentials from `lookout secrets
init` refuses clients without a certificate, an authenticated actor cannot put weights, control or
transitions under another id, a pilot cannot rearm the (sim twin) robot while an operator can, and
a router refuses to listen beyond loopback without authentication. All on 127.0.0.1."""

from __future__ import annotations

import stat
import time
from pathlib import Path

import pytest

from lookout import auth, codec, keys
from lookout.messages import BridgeControl, BridgeStatus, Estop
from lookout.procs import start_router
from lookout.transport import ZenohBus

from helpers import Recorder, lookout_cmd, wait_until

RID = "sec1"


@pytest.fixture
def secrets(tmp_path, procs) -> Path:
    d = tmp_path / "secrets"
    child = procs.start("secrets", lookout_cmd("secrets", "init", str(d), "--actors", "2"))
    assert child.wait(60) == 0, procs.log("secrets")
    return d


@pytest.fixture
def secure_router(procs, secrets) -> str:
    return start_router(procs, extra=["--secrets", str(secrets)], timeout_s=30)[1]


def creds(secrets: Path, identity: str) -> auth.Credentials:
    return auth.Credentials(str(secrets), identity)


def test_secrets_are_private_files(secrets):
    files = list(secrets.iterdir())
    assert {"ca.pem", "ca.key", "router.pem", "learner.key", "actor-1.pem", "operator.key"} <= {f.name for f in files}
    every = list(secrets.rglob("*"))  # with the compose/<service>/ copies
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in every if f.is_file())
    assert all(stat.S_IMODE(d.stat().st_mode) == 0o700 for d in [secrets, *(d for d in every if d.is_dir())])
    assert (secrets / "compose" / "learner" / "learner.key").is_file()


@pytest.mark.timeout(90)
def test_unauthenticated_clients_are_refused(secure_router, secrets):
    assert secure_router.startswith("tls/127.0.0.1:")
    # no TLS at all, on the router's port
    with pytest.raises(ConnectionError):
        ZenohBus("tcp/" + secure_router[4:], timeout_s=2, creds=auth.Credentials())
    # TLS that trusts the CA but presents no client certificate
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([secure_router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(secrets / "ca.pem")}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    # and an authenticated one gets in
    ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "observer")).close()


@pytest.mark.timeout(90)
def test_an_actor_may_put_only_its_own_keys(secure_router, secrets):
    run = "secrun"
    learner = ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "learner"))
    actor = ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "actor-0"))
    observer = ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "observer"))
    got: list[tuple[str, bytes]] = []
    try:
        observer.subscribe(f"lookout/{run}/**", lambda k, d: got.append((k, d)))
        learner.serve(keys.weights_latest(run), lambda: b"current weights")
        time.sleep(0.5)  # let the declarations reach the router (the probe below proves they did)
        probe = learner.publisher(keys.learner_stats(run))
        wait_until(lambda: probe.put(b"probe") or any(d == b"probe" for _, d in got), 20, "learner stats delivered")
        for key in (keys.weights(run), keys.control(run), keys.transitions(run, 1), keys.actor_stats(run, 1)):
            actor.publisher(key).put(b"forged")
        actor.publisher(keys.transitions(run, 0)).put(b"own batch")
        actor.publisher(keys.actor_stats(run, 0)).put(b"own stats")
        wait_until(lambda: {b"own batch", b"own stats"} <= {d for _, d in got}, 20, "the actor's own keys delivered")
        replies: list[bytes] = []
        actor.request(keys.weights_latest(run), lambda k, d: replies.append(d))
        wait_until(lambda: replies, 20, "the learner's weights_latest answers an actor")
        time.sleep(0.5)  # anything forged would have arrived with (or before) the actor's own messages
        assert not [k for k, d in got if d == b"forged"], got
        # nobody but the learner may serve weights_latest
        actor.serve(keys.weights_latest(run), lambda: b"forged weights")
        replies.clear()
        observer.request(keys.weights_latest(run), lambda k, d: replies.append(d))
        wait_until(lambda: replies, 20, "a reply to the observer")
        time.sleep(0.5)
        assert replies == [b"current weights"]
    finally:
        for b in (actor, learner, observer):
            b.close()


@pytest.mark.timeout(150)
def test_pilot_cannot_rearm_operator_can(procs, secure_router, secrets):
    procs.start(
        "sim",
        lookout_cmd(
            "sim",
            "--robot-id",
            RID,
            "--router",
            secure_router,
            "--secrets",
            str(secrets),
            "--set",
            "env.task=line_tracking",
        ),
    )
    pilot = ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "pilot"))
    operator = ZenohBus(secure_router, timeout_s=20, creds=creds(secrets, "operator"))
    rec = Recorder()
    try:
        pilot.subscribe(keys.robot_bridge_status(RID), rec.handler(BridgeStatus))
        status_key = keys.robot_bridge_status(RID)
        wait_until(lambda: rec.get(status_key), 60, "the twin's status")

        def state(since: float = 0.0) -> str:
            msgs = rec.get(status_key, since)
            return msgs[-1].state if msgs else ""

        # anyone authenticated may e-stop
        pilot.publisher(keys.robot_estop(RID)).put(codec.encode(Estop(stamp=time.time(), reason="pilot")))
        wait_until(lambda: state() == "ESTOP", 30, "ESTOP after the pilot's e-stop")
        # the pilot's rearm never reaches the twin
        rearm = codec.encode(BridgeControl(request="rearm", stamp=time.time()))
        pilot.publisher(keys.robot_bridge_control(RID)).put(rearm)
        time.sleep(1.0)
        since = time.time()
        wait_until(lambda: rec.get(status_key, since), 10, "a status after the pilot's rearm")
        assert state(since) == "ESTOP"
        # the operator's does
        operator.publisher(keys.robot_bridge_control(RID)).put(rearm)
        wait_until(lambda: state() == "ACTIVE", 30, "ACTIVE after the operator's rearm")
    finally:
        pilot.close()
        operator.close()


@pytest.mark.timeout(60)
def test_router_beyond_loopback_needs_auth(procs):
    child = procs.start("open", lookout_cmd("router", "--router", "tcp/0.0.0.0:0"))
    assert child.wait(30) == 2
    assert "without authentication" in procs.log("open")
