"""tf_tree: robot_state_publisher and static broadcaster, plus a TF lookup queryable."""
