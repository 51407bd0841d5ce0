# A fleet: every robot runs its own router and encoder_bridge, its router joined to the external
# unit's router (router.connect); localisation, tf_tree and joint_states of all robots run on
# the unit as containers of 25 robots each (python -m services.container, odom handed over
# in-process). A robot's router or Wi-Fi that drops heals by itself: Zenoh retries the link.
#   unit:   docker compose -f docker-compose.fleet.yml --profile unit up
#   robot:  ODOS_ROBOT=robot7 ODOS_UNIT_ADDRESS=<unit's address> \
#           docker compose -f docker-compose.fleet.yml --profile robot up
# Fifty robots here (robot1..robot50); add a container per 25 more (robot{51..75}, ...).
x-service: &service
  image: odos:0.1.0
  build: .
  restart: unless-stopped
  volumes:
    - ./deploy:/etc/odos:ro

x-health: &health
  # the process rewrites its own ODOS_HEALTH_FILE.<ns>.<service> every second while no handler
  # is stuck (a container of a fleet: <ns> its first robot)
  test: ["CMD-SHELL", "test $$(( $$(date +%s) - $$(stat -c %Y /tmp/odos.health.*) )) -lt 5"]
  interval: 5s
  timeout: 4s
  retries: 5
  start_period: 10s

x-unit-env: &unit-env
  ODOS_PARAMS_FILE: /etc/odos/odos.toml
  ODOS_HEALTH_FILE: /tmp/odos.health
  ODOS_CONNECT: tcp/unit-router:7447

services:
  unit-router:
    <<: *service
    profiles: ["unit"]
    command: ["python", "-m", "services.router", "--config", "/etc/odos/router.json5"]
    environment:
      ODOS_PARAMS_FILE: /etc/odos/odos.toml
      ODOS_HEALTH_FILE: /tmp/odos.health
    ports:
      - "7447:7447"
    healthcheck:
      <<: *health

  fleet-1:
    <<: *service
    profiles: ["unit"]
    command: ["python", "-m", "services.container"]
    environment:
      <<: *unit-env
      ODOS_LOCALISATION_NAMESPACES: "robot{1..25}"
    depends_on:
      unit-router:
        condition: service_healthy
    healthcheck:
      <<: *health

  fleet-2:
    <<: *service
    profiles: ["unit"]
    command: ["python", "-m", "services.container"]
    environment:
      <<: *unit-env
      ODOS_LOCALISATION_NAMESPACES: "robot{26..50}"
    depends_on:
      unit-router:
        condition: service_healthy
    healthcheck:
      <<: *health

  robot-router:
    <<: *service
    profiles: ["robot"]
    command: ["python", "-m", "services.router", "--config", "/etc/odos/router.json5"]
    environment:
      ODOS_PARAMS_FILE: /etc/odos/odos.toml
      ODOS_HEALTH_FILE: /tmp/odos.health
      ODOS_ROUTER_CONNECT: tcp/${ODOS_UNIT_ADDRESS:?set ODOS_UNIT_ADDRESS to the unit's address}:7447
    ports:
      - "7447:7447"
    healthcheck:
      <<: *health

  encoder_bridge:
    <<: *service
    profiles: ["robot"]
    command: ["python", "-m", "services.encoder_bridge"]
    environment:
      ODOS_PARAMS_FILE: /etc/odos/odos.toml
      ODOS_HEALTH_FILE: /tmp/odos.health
      ODOS_CONNECT: tcp/robot-router:7447
      ODOS_NS: ${ODOS_ROBOT:-robot1}
    depends_on:
      robot-router:
        condition: service_healthy
    healthcheck:
      <<: *health
