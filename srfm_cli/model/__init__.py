"""The robot model: mode shapes, kinematics, dynamics, impact and the slow/fast split."""
