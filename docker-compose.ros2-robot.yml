# The real Puzzlebot: its Hackerboard speaks micro-ROS, so on the robot (the Jetson) a micro-ROS
# agent turns it into a DDS participant and a zenoh-bridge-ros2dds carries its topics onto
# odos's router ("bridge" format). The encoder bridge then takes /VelocityEncR and /VelocityEncL
# (std_msgs/Float32, rad/s) instead of the simulator, and odos's cmd_vel reaches /cmd_vel.
#   docker compose -f docker-compose.yml -f docker-compose.ros2-robot.yml up
# Bridge config: deploy/zenoh-bridge-ros2dds.json5 (its `namespace` must be odos's
# ros2.bridge_namespace, empty by default; its `allow` lists the routed topics).
services:
  micro_ros_agent:
    image: microros/micro-ros-agent:jazzy
    restart: unless-stopped
    command: ["serial", "--dev", "${PUZZLEBOT_SERIAL:-/dev/ttyUSB0}", "-b", "115200"]
    devices:
      - "${PUZZLEBOT_SERIAL:-/dev/ttyUSB0}:${PUZZLEBOT_SERIAL:-/dev/ttyUSB0}"
    network_mode: host  # DDS discovery with the bridge on the robot's own host
    ipc: host

  zenoh_bridge_ros2dds:
    image: eclipse/zenoh-bridge-ros2dds:1.10.2
    restart: unless-stopped
    command: ["-c", "/etc/odos/zenoh-bridge-ros2dds.json5"]
    volumes:
      - ./deploy:/etc/odos:ro
    network_mode: host
    ipc: host
    depends_on:
      router:
        condition: service_healthy

  encoder_bridge:
    environment:
      ODOS_ROS2_FORMAT: bridge
  localisation:
    environment:
      ODOS_ROS2_FORMAT: bridge
  tf_tree:
    environment:
      ODOS_ROS2_FORMAT: bridge
  joint_states:
    environment:
      ODOS_ROS2_FORMAT: bridge
