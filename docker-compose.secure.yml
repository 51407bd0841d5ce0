# A secured deployment: TLS only, mutual authentication (one certificate per service and tool)
# and a router ACL with default deny (see README, Security). The identities are mounted at run
# time (never baked into the image: .dockerignore) and read by the image's user, uid 10001:
#   odos certs deploy/secure --host router --host <robot's name or address>
#   mv deploy/secure/ca.key <somewhere off the robot>       # the CA's key belongs on no robot
#   sudo chown -R 10001:10001 deploy/secure                 # keys 0600: that user alone reads them
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
# Another folder: ODOS_SECURE_DIR=/srv/odos-secure docker compose ... (the configs name their
# files relative to themselves, so the folder works wherever it is mounted).
# Tools from outside: odos nodes -e tls/<robot>:7447 --secure <copy of the folder> --as monitor
x-secure: &secure
  user: "10001:10001"
  volumes:
    - ./deploy:/etc/odos:ro
    - ${ODOS_SECURE_DIR:-./deploy/secure}:/etc/odos/secure:ro

services:
  router:
    <<: *secure
    command: ["python", "-m", "services.router", "--secure", "/etc/odos/secure",
              "-l", "tls/0.0.0.0:7447"]
  encoder_bridge:
    <<: *secure
    command: ["python", "-m", "services.encoder_bridge", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  localisation:
    <<: *secure
    command: ["python", "-m", "services.localisation", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  tf_tree:
    <<: *secure
    command: ["python", "-m", "services.tf_tree", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  joint_states:
    <<: *secure
    command: ["python", "-m", "services.joint_states", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
