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
  ODOS_CONNECT: tcp/${ODOS_ROBOT_ADDRESS:?set ODOS_ROBOT_ADDRESS to the robot's address}:7447
  ODOS_NS: puzzlebot

x-health: &health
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
      test: ["CMD", "odos", "probe", "localisation"]
  tf_tree:
    <<: *service
    command: ["python", "-m", "services.tf_tree"]
    environment:
      <<: *env
    healthcheck:
      <<: *health
      test: ["CMD", "odos", "probe", "tf_tree"]
  joint_states:
    <<: *service
    command: ["python", "-m", "services.joint_states"]
    environment:
      <<: *env
    healthcheck:
      <<: *health
      test: ["CMD", "odos", "probe", "joint_states"]
