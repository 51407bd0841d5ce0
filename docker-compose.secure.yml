# A secured deployment: TLS only, mutual authentication (one certificate per service and tool)
# and a router ACL with default deny (see README, Security).
#   odos certs deploy/secure --host router --host <robot's name or address>
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
# Tools from outside: odos nodes -e tls/<robot>:7447 --secure deploy/secure --as monitor
services:
  router:
    command: ["python", "-m", "services.router", "--secure", "/etc/odos/secure",
              "-l", "tls/0.0.0.0:7447"]
  encoder_bridge:
    command: ["python", "-m", "services.encoder_bridge", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  localisation:
    command: ["python", "-m", "services.localisation", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  tf_tree:
    command: ["python", "-m", "services.tf_tree", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
  joint_states:
    command: ["python", "-m", "services.joint_states", "--secure", "/etc/odos/secure"]
    environment:
      ODOS_CONNECT: tls/router:7447
