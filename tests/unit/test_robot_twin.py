"""The sim twin's command gate (the rest of the twin is tested as a real process)."""

from lookout.envs.sim_twin import CommandGate


def test_command_gate_drops_stale_and_reordered_commands():
    g = CommandGate(max_age_s=0.5)
    now = 1000.0
    assert g.accept(0, now, now)
    assert g.accept(1, now + 0.01, now + 0.01)
    assert not g.accept(1, now + 0.01, now + 0.02)      # a duplicate
    assert not g.accept(0, now, now + 0.02)             # reordered: older seq, older stamp
    assert not g.accept(5, now - 1.0, now + 0.02)       # stamped too long ago
    assert g.accept(0, now + 0.1, now + 0.1)            # a restarted sender: seq again from 0, newer stamp
