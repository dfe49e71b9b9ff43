# handeye's REST service (the simulated cell by default).
#
#   docker build -t handeye .
#   docker run -p 8000:8000 -v handeye-data:/data [-e HANDEYE_TOKEN=<secret>] handeye
#
# The dashboard is at http://localhost:8000/. Every POST/PUT/DELETE needs
# "Authorization: Bearer <token>": HANDEYE_TOKEN, or the token the service
# generates at its first start (printed once in the container's log, stored
# owner-only next to the database in /data; `handeye token` prints it). The
# service listens on 0.0.0.0 in the container, so reads need the token too
# (api.read_requires_token); clients that reach it by the machine's name or
# address need that name in api.allowed_hosts. For a real cell mount its config
# and point --config at it, e.g. -v /etc/handeye/cell.yaml:/app/configs/cell.yaml:ro.
# Relative paths in the config (api.db_path, output.dir) resolve under /data.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY solver ./solver
COPY planner ./planner
COPY service ./service
COPY configs ./configs
RUN pip install . \
    && useradd --create-home --uid 10001 handeye \
    && mkdir -p /data \
    && chown handeye:handeye /data

USER handeye
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4).status == 200 else 1)"]

CMD ["handeye", "serve", "--config", "/app/configs/sim.yaml", "--host", "0.0.0.0"]
