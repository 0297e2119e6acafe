# syntax=docker/dockerfile:1
# One image for the services (and the optional ROS 2 and Foxglove bridges); the container's command picks one:
#   docker run --rm tta services.segmenter      (see docker-compose.yml)
ARG PYTHON_IMAGE=python:3.11-slim

# --- build: wheels for the package, its run-time dependencies, the ros2 and foxglove extras ----
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY tta ./tta
RUN pip wheel --wheel-dir /wheels ".[ros2,foxglove]"

# --- run ----------------------------------------------------------------------------------------
FROM ${PYTHON_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels "tta[ros2,foxglove]"
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/tta --shell /usr/sbin/nologin tta \
    && mkdir -p /var/lib/tta /etc/tta /opt/tta/models \
    && chown tta:tta /var/lib/tta
# The shipped models (slots: docs/segmentation.md); docker-compose.yml mounts ./models over this folder.
COPY models/ /opt/tta/models/
ENV TTA_SEGMENTER__MODELS_DIR=/opt/tta/models
USER tta
WORKDIR /var/lib/tta
ENTRYPOINT ["python", "-m"]
CMD ["services.fuser"]
