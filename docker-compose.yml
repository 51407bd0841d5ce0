# odos on one host: `docker compose up`. Every service connects to the router by name with
# multicast scouting off (deploy/router.json5, deploy/odos.toml), restarts on failure, and is
# healthy while its own health file is fresh (each process rewrites it every second while no
# handler is stuck; `odos probe` is the same check through the router).
# Two robots: docker compose -f docker-compose.yml -f docker-compose.two-robots.yml up
# Localisation on an external computing unit: see docker-compose.ecu.yml.
# The real Puzzlebot (micro-ROS agent + zenoh-bridge-ros2dds beside odos):
#   docker compose -f docker-compose.yml -f docker-compose.ros2-robot.yml up
name: odos

x-service: &service
  image: odos:0.1.0
  build: .
  restart: unless-stopped
  volumes:
    - ./deploy:/etc/odos:ro
  depends_on:
    router:
      condition: service_healthy

x-env: &env
  ODOS_PARAMS_FILE: /etc/odos/odos.toml
  ODOS_HEALTH_FILE: /tmp/odos.health
  ODOS_CONNECT: tcp/router:7447
  ODOS_NS: puzzlebot
  # ROS 2 on the wire: off, rmw_zenoh or bridge (see docker-compose.ros2-robot.yml)
  ODOS_ROS2_FORMAT: ${ODOS_ROS2_FORMAT:-off}

x-health: &health
  # the service rewrites its own health file, ODOS_HEALTH_FILE.<ns>.<service> (one per process,
  # never shared), every second while no handler is stuck: a shell reads its age (no Python, no
  # Zenoh session per check), and a foreign token cannot fake it
  test: ["CMD-SHELL", "test $$(( $$(date +%s) - $$(stat -c %Y /tmp/odos.health.*) )) -lt 5"]
  interval: 5s
  timeout: 4s
  retries: 5
  start_period: 10s

services:
  router:
    image: odos:0.1.0
    build: .
    restart: unless-stopped
    command: ["python", "-m", "services.router", "--config", "/etc/odos/router.json5"]
    volumes:
      - ./deploy:/etc/odos:ro
    environment:
      ODOS_PARAMS_FILE: /etc/odos/odos.toml
      ODOS_HEALTH_FILE: /tmp/odos.health
    ports:
      - "7447:7447"
    healthcheck:
      <<: *health

  encoder_bridge:
    <<: *service
    command: ["python", "-m", "services.encoder_bridge"]
    environment:
      <<: *env
    healthcheck:
      <<: *health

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
