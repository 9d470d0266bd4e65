"""The policy on the robot: export (bundle), the pilot, the camera publisher, the deploy script and
the systemd units. Imports ``lookout``, ``lookout.envs.spaces`` and torch; never the learner at run time
(a bundle is self-contained TorchScript)."""
