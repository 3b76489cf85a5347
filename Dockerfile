# gaitlab REST service: docker build -t gaitlab . && docker run -p 8000:8000 -v gaitlab-data:/data \
#   -e GAITLAB_API_KEYS=<a long random key> gaitlab        (podman: podman build --format docker ...)
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md constraints.txt ./
COPY gaitlab ./gaitlab
COPY service ./service
# Versions come from constraints.txt (`make lock` refreshes it), so a rebuild installs what was tested.
# The service only writes .rrd files: the bundled Rerun viewer (rerun_cli, ~280 MB) and its `rerun` script go;
# so do the `fastapi` and `httpx` scripts (they need extras not installed and only say so), and the
# dependencies' own test suites and C headers (~100 MB), which nothing in the image uses.
# DL3013: this installs the project itself; its dependencies are pinned by constraints.txt.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir --prefix=/install -c constraints.txt ".[service]" \
    && rm -rf /install/lib/python3.11/site-packages/rerun_cli /install/bin/rerun /install/bin/fastapi /install/bin/httpx \
    && find /install/lib/python3.11/site-packages -type d -name tests -prune -exec rm -rf {} + \
    && rm -rf /install/lib/python3.11/site-packages/pyarrow/include /install/lib/python3.11/site-packages/pyarrow/src \
              /install/lib/python3.11/site-packages/numpy/_core/include

FROM python:3.11-slim
# PYTHONSAFEPATH: `python -m service.server` does not put the working directory (the data volume) on
# sys.path, so nothing written into /data is ever imported.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PYTHONSAFEPATH=1 \
    GAITLAB_DATA_DIR=/data
COPY --from=build /install /usr/local
RUN groupadd --system --gid 10001 gaitlab \
    && useradd --system --uid 10001 --gid 10001 --home-dir /data --shell /usr/sbin/nologin gaitlab \
    && mkdir -p /data \
    && chown gaitlab:gaitlab /data
USER 10001:10001
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status != 200)"]
# Binding 0.0.0.0 needs API keys (GAITLAB_API_KEYS or GAITLAB_API_KEYS_FILE); without them the server refuses.
CMD ["python", "-m", "service.server", "--host", "0.0.0.0", "--port", "8000"]
