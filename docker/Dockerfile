# The Mirror Touch demo server (mtnet demo): the browser pages, the 3D view, the REST
# API and the live stream of the shipped demo model, on port 8000, as a non-root user.
#
#   docker build -f docker/Dockerfile -t mirror-touch .          (from the repository root)
#   docker run -p 127.0.0.1:8000:8000 -e MTNET_TOKEN=... -v mtnet-data:/data mirror-touch
#
# docs/deploy.md: build arguments, the volume, the token, a reverse proxy with TLS.

# ---- requirements: the dependency list of pyproject.toml, alone, so that an edit
# elsewhere in pyproject.toml (a dev tool, a comment) does not reinstall them below
FROM python:3.11-slim AS requirements
COPY pyproject.toml /pyproject.toml
RUN python3 -c "import tomllib; print('\n'.join(tomllib.load(open('/pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /requirements.txt

# ---- build: a virtual environment with torch (CPU), the dependencies and the project
FROM python:3.11-slim AS build

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# The same path as in the final stage: the venv's scripts name their interpreter by path.
RUN python3 -m venv /opt/venv

# Where pip finds the CPU build of torch. The public index's torch for Linux is the
# CUDA build (several GB of NVIDIA libraries); PyTorch's CPU wheel index has the
# "+cpu" build, which pip then prefers for the pin torch==2.13.0 (a local version
# sorts higher). Give that index, a mirror of it, or any index holding the +cpu
# wheel; unset, pip's default index must serve the CPU build itself.
ARG TORCH_INDEX_URL
# Optional: the index for everything else (a company mirror, say); unset, pip's default.
ARG PIP_INDEX_URL

# torch first, in its own layer: the largest download, and the one that changes least.
# The build stops here rather than ship a CUDA build by mistake.
RUN PIP_EXTRA_INDEX_URL="$TORCH_INDEX_URL" pip install torch==2.13.0 \
 && python -c "import sys, torch; sys.exit(f'got a CUDA build of torch ({torch.__version__}): give --build-arg TORCH_INDEX_URL=<a CPU index>' if torch.version.cuda else 0)"

# The other dependencies: reinstalled only when their list changes.
COPY --from=requirements /requirements.txt /tmp/requirements.txt
RUN pip install -r /tmp/requirements.txt

# The project as a wheel (the demo model and the pages ship inside it), installed
# in the final stage: a change to the source then rebuilds only that small layer.
COPY . /src
RUN pip wheel --no-deps --wheel-dir /wheels /src

# ---- final: the base image, the environment, an unprivileged user
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/venv/bin:$PATH

RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/mtnet mtnet \
 && mkdir /data \
 && chown mtnet:mtnet /data

COPY --from=build /opt/venv /opt/venv
COPY --from=build /wheels /tmp/wheels
RUN pip install --no-deps --no-index --no-cache-dir /tmp/wheels/*.whl \
 && rm -rf /tmp/wheels
COPY docker/healthcheck.py /usr/local/bin/mtnet-healthcheck

# Numeric, so that a host or an orchestrator (runAsNonRoot) can tell it is not root.
USER 10001:10001
WORKDIR /home/mtnet
# The job database, uploads and results. A named volume takes this directory's
# owner (uid 10001); a bind-mounted host directory must be writable by that uid.
VOLUME ["/data"]

# The token every route requires: -e MTNET_TOKEN=... at run time; without one the
# demo makes one, keeps it in /data/demo-token and prints the share URL that
# carries it (docker logs). Other MTNET_* settings: docs/server.md.
ENV MTNET_HOST=0.0.0.0 \
    MTNET_PORT=8000 \
    MTNET_DATA_DIR=/data
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 CMD ["mtnet-healthcheck"]

# The browser demo (pages, 3D view, sample clips) and the whole REST API; the API
# alone: docker run ... mirror-touch mtnet serve (which wants MTNET_TOKEN).
CMD ["mtnet", "demo", "--no-browser", "--log-level", "info"]
