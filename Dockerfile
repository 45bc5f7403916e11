# Production image of the latchgraph service (CPU only).
#
#   podman build -t latchgraph .
#   podman run -p 8000:8000 -e LATCHGRAPH_API_KEYS=change-me-please -v latchgraph-data:/data latchgraph
#
# Listening on 0.0.0.0 needs API keys (the service refuses a public address without them).
# BASE_IMAGE is any Debian bookworm root filesystem (the container test imports one made with
# debootstrap as localhost/base); TORCH_INSTALL names the CPU build of torch, installed first so
# that `pip install .` never pulls the multi-GB CUDA build.
ARG BASE_IMAGE=docker.io/library/debian:bookworm-slim
FROM ${BASE_IMAGE}

ARG TORCH_INSTALL="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
ARG PIP_CERT=""
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1

# Python 3.11 (bookworm's), and Mesa's software EGL so MuJoCo can render rollout videos headless.
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 \
 && rm -rf /var/lib/apt/lists/* \
 && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

RUN PIP_CERT="${PIP_CERT}" pip install ${TORCH_INSTALL}

WORKDIR /src
COPY pyproject.toml README.md ./
COPY model ./model
COPY simulator ./simulator
COPY service ./service
RUN PIP_CERT="${PIP_CERT}" pip install . && rm -rf /src /root/.cache

RUN useradd --system --uid 10001 --create-home --home-dir /home/latchgraph latchgraph \
 && mkdir -p /data && chown latchgraph:latchgraph /data
USER latchgraph
WORKDIR /home/latchgraph
ENV LATCHGRAPH_DATA_DIR=/data \
    MUJOCO_GL=egl \
    PORT=8000
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
  CMD python -c "import os, sys, urllib.request; url = 'http://127.0.0.1:%s/healthz' % os.environ['PORT']; \
sys.exit(urllib.request.urlopen(url, timeout=4).status != 200)"

# PORT moves the listening port (and the health check with it).
CMD exec latchgraph serve --host 0.0.0.0 --port "$PORT"
