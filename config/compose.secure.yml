# Secure bus for the vehicle deployment: TLS, user/password and access control on the zenoh router
# (docs/security.md). An override of docker-compose.yml:
#
#   TTA_SECRETS_DIR=/etc/tta-secrets TTA_API_TOKEN=... \
#     docker compose -f docker-compose.yml -f config/compose.secure.yml up -d --build
#
# TTA_SECRETS_DIR (outside this repository) holds ca.pem, router.pem, router.key (the router's
# certificate must name "zenoh" and 127.0.0.1), zenoh-users.txt (user:password lines) and one
# password file per service: fuser.password, mapper.password, segmenter.password, and ros2.password /
# foxglove.password for the optional bridges (--profile ros2 / foxglove; empty files when not used).
# Sensor drivers on the host then join on tls/127.0.0.1:7447 with the CA and a user of their own; the
# robot's ROS 2 nodes with the user rosnode (docs/ros2.md, "Behind the secure router").

x-tta-secure-env: &tta-secure-env
  TTA_ZENOH__CONNECT: '["tls/zenoh:7447"]'
  TTA_ZENOH__TLS_ROOT_CA: /run/secrets/zenoh-ca

services:
  zenoh:
    command: ["-c", "/etc/zenoh/zenoh-router-secure.json5"]
    volumes:
      - ./config/zenoh-router-secure.json5:/etc/zenoh/zenoh-router-secure.json5:ro
      - ${TTA_SECRETS_DIR:?set TTA_SECRETS_DIR to the folder of certificates and passwords}/ca.pem:/etc/zenoh/tls/ca.pem:ro
      - ${TTA_SECRETS_DIR}/router.pem:/etc/zenoh/tls/router.pem:ro
      - ${TTA_SECRETS_DIR}/router.key:/etc/zenoh/tls/router.key:ro
      - ${TTA_SECRETS_DIR}/zenoh-users.txt:/etc/zenoh/users.txt:ro

  fuser:
    environment:
      <<: *tta-secure-env
      TTA_ZENOH__USER: fuser
      TTA_ZENOH__PASSWORD_FILE: /run/secrets/zenoh-fuser
    secrets: [zenoh-ca, zenoh-fuser]

  mapper:
    environment:
      <<: *tta-secure-env
      TTA_ZENOH__USER: mapper
      TTA_ZENOH__PASSWORD_FILE: /run/secrets/zenoh-mapper
    secrets: [zenoh-ca, zenoh-mapper]

  segmenter:
    environment:
      <<: *tta-secure-env
      TTA_ZENOH__USER: segmenter
      TTA_ZENOH__PASSWORD_FILE: /run/secrets/zenoh-segmenter
    secrets: [zenoh-ca, zenoh-segmenter]

  ros2:
    environment:
      <<: *tta-secure-env
      TTA_ZENOH__USER: ros2
      TTA_ZENOH__PASSWORD_FILE: /run/secrets/zenoh-ros2
    secrets: [zenoh-ca, zenoh-ros2]

  foxglove:
    environment:
      <<: *tta-secure-env
      TTA_ZENOH__USER: foxglove
      TTA_ZENOH__PASSWORD_FILE: /run/secrets/zenoh-foxglove
    secrets: [zenoh-ca, zenoh-foxglove]

secrets:
  zenoh-ca:
    file: ${TTA_SECRETS_DIR}/ca.pem
  zenoh-fuser:
    file: ${TTA_SECRETS_DIR}/fuser.password
  zenoh-mapper:
    file: ${TTA_SECRETS_DIR}/mapper.password
  zenoh-segmenter:
    file: ${TTA_SECRETS_DIR}/segmenter.password
  zenoh-ros2:
    file: ${TTA_SECRETS_DIR}/ros2.password
  zenoh-foxglove:
    file: ${TTA_SECRETS_DIR}/foxglove.password
