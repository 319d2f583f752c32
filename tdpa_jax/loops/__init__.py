"""The P-F teleoperation steps and rollouts: ``teleop`` (Euclidean) and ``se3_teleop`` (SE(3)), generic
over the slave (``se3_teleop.SlaveModel``). Import ``core`` and ``devices`` only; never a slave."""
