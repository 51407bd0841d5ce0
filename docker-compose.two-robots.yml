# Two robots through one router:
#   docker compose -f docker-compose.yml -f docker-compose.two-robots.yml up
# robot1 takes over the base services (keys robot1/..., frames robot1/odom, ...); robot2 drives a
# circle. Both hang from the shared `map` frame.
x-service: &service
  image: odos:0.1.0
  build: .
  restart: unless-stopped
  volumes:
    - ./deploy:/etc/odos:ro
  depends_on:
    router:
      condition: service_healthy

x-env2: &env2
  ODOS_PARAMS_FILE: /etc/odos/odos.toml
  ODOS_HEALTH_FILE: /tmp/odos.health
  ODOS_CONNECT: tcp/router:7447
  ODOS_NS: robot2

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
  encoder_bridge:
    environment:
      ODOS_NS: robot1
  localisation:
    environment:
      ODOS_NS: robot1
  tf_tree:
    environment:
      ODOS_NS: robot1
  joint_states:
    environment:
      ODOS_NS: robot1

  encoder_bridge_robot2:
    <<: *service
    command: ["python", "-m", "services.encoder_bridge", "--path", "circle"]
    environment:
      <<: *env2
    healthcheck:
      <<: *health
  localisation_robot2:
    <<: *service
    command: ["python", "-m", "services.localisation"]
    environment:
      <<: *env2
    healthcheck:
      <<: *health
  tf_tree_robot2:
    <<: *service
    command: ["python", "-m", "services.tf_tree", "--map-to-odom", "2,0,0,0,0,0"]
    environment:
      <<: *env2
    healthcheck:
      <<: *health
  joint_states_robot2:
    <<: *service
    command: ["python", "-m", "services.joint_states"]
    environment:
      <<: *env2
    healthcheck:
      <<: *health
