# calib study server: migrations, then serve. Configure with CALIB_* variables (docs/deploy.md).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    CALIB_VAR_DIR=/var/lib/calib HOST=0.0.0.0 PORT=8000 WORKERS=2

# gcc: the adaptive condition's solver processes compile REMP's NLP functions once, into
# the data volume's cache (docs/deploy.md, "Compiled solvers"); without it they run slower.
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /srv/calib
COPY pyproject.toml constraints.txt README.md ./
COPY planner ./planner
COPY app ./app
RUN pip install -c constraints.txt -e .
COPY alembic.ini ./
COPY migrations ./migrations
COPY templates ./templates
COPY static ./static

RUN useradd --system --uid 10001 --home-dir /var/lib/calib --create-home calib
USER calib
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=120s --retries=3 \
    CMD python -c "import os, urllib.request; urllib.request.urlopen(f'http://127.0.0.1:{os.environ[\"PORT\"]}/healthz', timeout=2)"
# `serve` applies the migrations and prepares the stimuli once, then starts the workers.
CMD ["sh", "-c", "exec python -m app serve --host \"$HOST\" --port \"$PORT\" --workers \"$WORKERS\""]
