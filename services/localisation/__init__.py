"""localisation: wheel motion -> nav_msgs/Odometry on {ns}/odom."""
