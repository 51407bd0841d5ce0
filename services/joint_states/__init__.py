"""joint_states: wheel joint positions and velocities from the odometry."""
