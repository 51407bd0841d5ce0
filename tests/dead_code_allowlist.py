"""vulture's allow-list: names no odos code reads but that are public API on purpose.

tests/unit/test_lint.py runs ``vulture odos schemas services bench tests/dead_code_allowlist.py``
and fails on any finding. Add a name here only with the reason it is kept; dead code is deleted.
"""

# ruff: noqa: B018, F821  (vulture's allow-list format: bare names and attribute reads)

# ROS 2 message fields: the wire contract carries them whether or not odos reads them
# (nav_msgs/Odometry covariances, sensor_msgs/JointState velocity and effort, sensor_msgs/Imu).
covariance
velocity
effort
orientation_covariance
angular_velocity_covariance
linear_acceleration
linear_acceleration_covariance

# odos.calibration.NoiseFit: the reference's share of the variance, reported with the fit.
reference_variance

# odos.odometry.GyroFilter.bias: the estimated bias (rad/s), public read-out of the filter state.
_.bias

# odos.odometry.WheelOdometry: the reference readings, set and read through getattr by name.
_._ref_ticks
_._ref_angles

# odos.tf.RigidTransform.apply: transform a point (tf2's doTransform for a point).
_.apply

# odos.config.LoadedConfig.deprecations: the renamed keys' notices (also logged), for callers.
deprecations

# odos.web.server: http.server's hooks and settings, called and read by the standard library
# (ThreadingHTTPServer and BaseHTTPRequestHandler), never by odos's own code.
_.daemon_threads
protocol_version
server_version
_.log_message
_.do_GET
_.do_POST
_.close_connection

# odos.ros2.cdr.encode_data: the inverse of decode_data (a dict -> CDR), public API of the module.
encode_data

# argcomplete reads an argparse action's .completer; selenium reads Options.binary_location.
_.completer
_.binary_location

# odos.runtime.ForkedProcess.communicate: subprocess.Popen's, for a caller that captures a
# child's output (the tests' CLI runner); odos's own code reads logs from files.
_.communicate
