# The MAHF service, and the Dask scheduler and workers it may run its jobs on (one image, three
# commands: see compose.yaml). Build from the repository root:
#   docker build -f docker/Dockerfile -t mahf-service .
FROM python:3.11-slim

# pymeshlab's wheel links against OpenGL/GLib/X libraries even when run headless
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 libgomp1 libxkbcommon0 \
      libegl1 libdbus-1-3 \
 && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 10001 mahf
WORKDIR /app
COPY pyproject.toml README.md ./
COPY mahf ./mahf
COPY pymeshlab_filters ./pymeshlab_filters
COPY service ./service
RUN pip install --no-cache-dir '.[dask]'

ENV MAHF_DATA_DIR=/data
RUN mkdir -p /data && chown mahf:mahf /data
VOLUME ["/data"]
USER mahf
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
CMD ["mahf-service", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
