# The MAHF service, and the Dask scheduler and workers it may run its jobs on (one image, three
# commands: see compose.yaml). Build from the repository root:
#   docker build -f docker/Dockerfile -t mahf-service .
# BASE is any Debian-like image with python3 (3.10 or newer) and its venv module: the official
# Python slim image by default. tests/containers.py builds one from Debian's own packages.
ARG BASE=python:3.11-slim

# 1. the project and its dependencies into a virtual environment (pip's caches and the
#    sources stay in this stage). The dependencies first, from pyproject.toml alone (empty
#    files stand in for the sources and the README), so that a change to them reuses that
#    layer.
FROM ${BASE} AS build
RUN python3 -m venv /opt/mahf
WORKDIR /src
COPY pyproject.toml ./
RUN mkdir mahf pymeshlab_filters service \
 && touch README.md mahf/__init__.py pymeshlab_filters/__init__.py service/__init__.py \
 && /opt/mahf/bin/pip install --no-cache-dir --no-compile '.[dask,postgres]' \
 && rm -rf README.md mahf pymeshlab_filters service build
COPY README.md ./
COPY mahf ./mahf
COPY pymeshlab_filters ./pymeshlab_filters
COPY service ./service
RUN /opt/mahf/bin/pip install --no-cache-dir --no-compile --no-deps --force-reinstall . \
 && /opt/mahf/bin/python -m compileall -q /opt/mahf/lib

# 2. the image: the base, the libraries pymeshlab's wheel links against, the environment
FROM ${BASE}
# pymeshlab's wheel and its plugins link against OpenGL/GLib/X and font libraries even when
# run headless (without libOpenGL.so.0 its readers do not load: "Unknown format for load")
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libopengl0 libegl1 libglib2.0-0 \
      libgomp1 libxkbcommon0 libdbus-1-3 libfontconfig1 libfreetype6 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /opt/mahf /opt/mahf
ENV PATH=/opt/mahf/bin:$PATH \
    MAHF_DATA_DIR=/data \
    PYTHONDONTWRITEBYTECODE=1
# the README's main job on the bundled mesh: an image whose readers cannot load fails here
RUN mkdir /tmp/check && cd /tmp/check && mahf --quiet --no-png && cd / && rm -rf /tmp/check

RUN useradd --create-home --uid 10001 mahf \
 && mkdir -p /data && chown mahf:mahf /data
VOLUME ["/data"]
USER mahf
WORKDIR /home/mahf
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
CMD ["mahf-service", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
