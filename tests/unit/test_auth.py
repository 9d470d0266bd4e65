"""lookout.auth without processes: the listen rule, the identities of commands, the ACL's shape."""

import pytest

from lookout import auth, keys
from lookout.config import SecurityConfig


def test_listen_beyond_loopback_needs_auth_or_insecure():
    assert "OPEN" in auth.check_listen("tcp/127.0.0.1:7447", auth.Credentials())
    assert "OPEN" in auth.check_listen("tcp/localhost:0", auth.Credentials())
    with pytest.raises(auth.InsecureListen):
        auth.check_listen("tcp/0.0.0.0:7447", auth.Credentials())
    with pytest.raises(auth.InsecureListen):
        auth.check_listen("tcp/[::]:7447", auth.Credentials())
    assert "--insecure" in auth.check_listen("tcp/0.0.0.0:7447", auth.Credentials(insecure=True))
    assert "authenticated" in auth.check_listen("tcp/0.0.0.0:7447", auth.Credentials(secrets_dir="/s"))
    assert auth.secure_endpoint("tcp/127.0.0.1:1") == "tls/127.0.0.1:1"


def test_identity_of_each_command():
    assert auth.use("actor", SecurityConfig(), 3).identity == "actor-3"
    assert auth.use("learner", SecurityConfig()).identity == "learner"
    assert auth.use("train", SecurityConfig()).identity == "supervisor"
    assert auth.use("bench codec", SecurityConfig()).identity == auth.OBSERVER
    assert auth.use("pilot", SecurityConfig(identity="operator")).identity == "operator"
    auth.use("test", SecurityConfig())


def test_acl_grants_per_identity():
    acl = auth.acl_config(["learner", "actor-0", "pilot", "operator", "observer"])
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["put:actor-0"]["key_exprs"] == [keys.transitions("*", 0), keys.actor_stats("*", 0)]
    assert keys.weights("*") in rules["put:learner"]["key_exprs"]
    assert rules["serve:learner"]["key_exprs"] == [keys.weights_latest("*")]
    assert rules["put:operator"]["key_exprs"] == [keys.robot_bridge_control("*"), keys.fleet_uninteresting("*")]
    assert keys.robot_bridge_control("*") not in rules["put:pilot"]["key_exprs"]
    assert "put:observer" not in rules  # read-only, and e-stop like everyone
    assert rules["estop"]["key_exprs"] == [keys.robot_estop("*")]
