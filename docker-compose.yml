# The vehicle deployment (DESIGN.md section 8): a Zenoh router and the three services as its clients.
#
#   TTA_API_TOKEN=... docker compose up -d --build
#
# Required: TTA_API_TOKEN (the fuser's REST write token). Optional: TTA_ROBOT (key prefix, default
# "robot"), ZENOH_IMAGE_TAG. The dashboard and API are on http://<vehicle>:8080/. Sensor drivers on
# the host join the router on tcp/127.0.0.1:7447.
#
# Each service's healthcheck asks its own /livez (200 while its worker loop turns, 503 once it has not
# for TTA_WATCHDOG_S); Docker only marks such a container unhealthy, so the `autoheal` container
# restarts every container labelled autoheal=true that turns unhealthy (a stuck worker, a frozen
# process). `restart: unless-stopped` restarts a service that exits.
name: tta

x-tta-env: &tta-env
  TTA_ROBOT: ${TTA_ROBOT:-robot}
  TTA_ZENOH__MODE: client
  TTA_ZENOH__CONNECT: '["tcp/zenoh:7447"]'
  TTA_HTTP__HOST: 0.0.0.0

x-tta-service: &tta-service
  build: .
  restart: unless-stopped
  init: true
  labels:
    autoheal: "true"
  volumes:
    - ./config:/etc/tta:ro

x-health-timing: &health-timing
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

services:
  zenoh:
    image: eclipse/zenoh:${ZENOH_IMAGE_TAG:-1.4.0}
    command: ["-c", "/etc/zenoh/zenoh-router.json5"]
    restart: unless-stopped
    init: true
    volumes:
      - ./config/zenoh-router.json5:/etc/zenoh/zenoh-router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"

  fuser:
    <<: *tta-service
    command: ["services.fuser"]
    environment:
      <<: *tta-env
      TTA_HTTP__PORT: "8080"
      TTA_API_TOKEN: ${TTA_API_TOKEN:?set TTA_API_TOKEN to the REST write token}
      TTA_FUSER__STATE_PATH: /var/lib/tta/tunables.json
      # remote dashboards read maps without a token on the vehicle; set token to require it for reads too
      TTA_FUSER__READ_ACCESS: ${TTA_READ_ACCESS:-open}
    volumes:
      - ./config:/etc/tta:ro
      - tta-state:/var/lib/tta
    ports:
      - "8080:8080"
    depends_on:
      zenoh:
        condition: service_started
    healthcheck:
      <<: *health-timing
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/livez', timeout=2).status == 200 else 1)"]

  mapper:
    <<: *tta-service
    command: ["services.mapper"]
    environment:
      <<: *tta-env
      TTA_HTTP__PORT: "8081"
    depends_on:
      zenoh:
        condition: service_started
      fuser:
        condition: service_healthy
    healthcheck:
      <<: *health-timing
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8081/livez', timeout=2).status == 200 else 1)"]

  segmenter:
    <<: *tta-service
    command: ["services.segmenter"]
    environment:
      <<: *tta-env
      TTA_HTTP__PORT: "8082"
      TTA_SEGMENTER__MODELS_DIR: /opt/tta/models
    volumes:
      - ./config:/etc/tta:ro
      - ./models:/opt/tta/models:ro
    depends_on:
      zenoh:
        condition: service_started
      fuser:
        condition: service_healthy
    healthcheck:
      <<: *health-timing
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8082/livez', timeout=2).status == 200 else 1)"]

  ros2:
    # optional, next to a ROS 2 robot: docker compose --profile ros2 up -d (docs/ros2.md). Settings as
    # TTA_ROS2__* variables (style rmw_zenoh | bridge, distro, domain id, namespace, topics); the robot's
    # rmw_zenohd or zenoh-bridge-ros2dds must reach the zenoh router (or the router connect to it).
    <<: *tta-service
    profiles: ["ros2"]
    command: ["services.ros2"]
    environment:
      <<: *tta-env
      TTA_HTTP__PORT: "8083"
      TTA_ROS2__STYLE: ${TTA_ROS2_STYLE:-rmw_zenoh}
      TTA_ROS2__DISTRO: ${TTA_ROS2_DISTRO:-jazzy}
      TTA_ROS2__DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    depends_on:
      zenoh:
        condition: service_started
      fuser:
        condition: service_healthy
    healthcheck:
      <<: *health-timing
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8083/livez', timeout=2).status == 200 else 1)"]

  foxglove:
    # optional, for Foxglove (app or desktop): docker compose --profile foxglove up -d (docs/foxglove.md), then
    # connect Foxglove to ws://<vehicle>:8765. Parameters are read-only unless TTA_FOXGLOVE_REST_TOKEN is set
    # (the fuser's REST token: parameter sets are forwarded to the fuser as PATCH /config).
    <<: *tta-service
    profiles: ["foxglove"]
    command: ["services.foxglove"]
    ports:
      - "8765:8765"
    environment:
      <<: *tta-env
      TTA_HTTP__PORT: "8084"
      TTA_FOXGLOVE__HOST: "0.0.0.0"
      TTA_FOXGLOVE__PORT: "8765"
      TTA_FOXGLOVE__FUSER_URL: "http://fuser:8080"
      TTA_FOXGLOVE__REST_TOKEN: ${TTA_FOXGLOVE_REST_TOKEN:-}
    depends_on:
      zenoh:
        condition: service_started
      fuser:
        condition: service_healthy
    healthcheck:
      <<: *health-timing
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8084/livez', timeout=2).status == 200 else 1)"]

  autoheal:
    # restarts the containers labelled autoheal=true whose healthcheck fails (Docker itself does not)
    image: willfarrell/autoheal:${AUTOHEAL_IMAGE_TAG:-1.2.0}
    restart: unless-stopped
    environment:
      AUTOHEAL_CONTAINER_LABEL: autoheal
      AUTOHEAL_INTERVAL: "5"
      AUTOHEAL_START_PERIOD: "30"
    volumes:
      - /var/run/docker.sock:/var/run/docker.sock

volumes:
  tta-state:
