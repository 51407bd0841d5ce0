# The external computing unit (a laptop, a Jetson): localisation, tf_tree and joint_states,
# connected over TCP to the router on the robot, which runs router + encoder_bridge:
#   robot:  docker compose up router encoder_bridge
#   unit:   ODOS_ROBOT_ADDRESS=<robot's address> docker compose -f docker-compose.ecu.yml up
x-service: &service
  image: odos:0.1.0
  build: .
  restart: unless-stopped
  volumes:
    - ./deploy:/etc/odos:ro

x-env: &env
  ODOS_PARAMS_FILE: /etc/odos/odos.toml
  ODOS_HEALTH_FILE: /tmp/odos.health
  ODOS_CONNECT: tcp/${ODOS_ROBOT_ADDRESS:?set ODOS_ROBOT_ADDRESS to the robot's address}:7447
  ODOS_NS: puzzlebot
  # odom, tf, tf_static and joint_states for RViz and the ros2 CLI on this unit: ROS 2 nodes
  # with RMW_IMPLEMENTATION=rmw_zenoh_cpp whose rmw_zenohd joins the robot's router, e.g.
  #   ZENOH_CONFIG_OVERRIDE='connect/endpoints=["tcp/<robot>:7447"]' ros2 run rmw_zenoh_cpp rmw_zenohd
  # (rmw_zenoh Jazzy >= 0.2.4, Kilted, Rolling >= 0.6.0; same ROS_DOMAIN_ID on both sides)
  ODOS_ROS2_FORMAT: ${ODOS_ROS2_FORMAT:-rmw_zenoh}
  ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}

x-health: &health
  # the service rewrites its own health file, ODOS_HEALTH_FILE.<ns>.<service> (one per process,
  # never shared), every second while no handler is stuck: a shell reads its age (no Python, no
  # Zenoh session per check), and a foreign token cannot fake it
  test: ["CMD-SHELL", "test $$(( $$(date +%s) - $$(stat -c %Y /tmp/odos.health.*) )) -lt 5"]
  interval: 5s
  timeout: 4s
  retries: 5
  start_period: 10s

name: odos-ecu
services:
  localisation:
    <<: *service
    command: ["python", "-m", "services.localisation"]
    environment:
      <<: *env
    healthcheck:
      <<: *health
  tf_tree:
    <<: *service
    command: ["python", "-m", "services.tf_tree"]
    environment:
      <<: *env
    healthcheck:
      <<: *health
  joint_states:
    <<: *service
    command: ["python", "-m", "services.joint_states"]
    environment:
      <<: *env
    healthcheck:
      <<: *health
