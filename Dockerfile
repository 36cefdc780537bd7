# pssfarm: one image for the API, the compositor and the workers (docker-compose.yml runs them).
# Debian bookworm + Python 3.11; Dr.Jit's LLVM back end needs LLVM 19 (bookworm's libllvm19).
# BASE: any Debian 12 image with python3 (and python3-venv where python3 is Debian's own);
# `make compose-test` builds on one made here from Debian's packages (deploy/compose-test/).
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

RUN apt-get update \
    && apt-get install -y --no-install-recommends libllvm19 \
    && rm -rf /var/lib/apt/lists/*

# A virtual environment: Debian's own python3 refuses a system-wide pip install (PEP 668).
RUN python3 -m venv /opt/pssfarm
ENV PATH=/opt/pssfarm/bin:$PATH \
    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DEFAULT_TIMEOUT=180 \
    PSSFARM_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/home/pssfarm/.cache/numba

WORKDIR /app
# Dependencies first, so code changes do not reinstall Mitsuba.
COPY pyproject.toml README.m[d] ./
RUN mkdir -p api services worker compositor cli \
    && touch api/__init__.py services/__init__.py worker/__init__.py compositor/__init__.py cli/__init__.py \
    && pip install . && pip uninstall -y pssfarm
COPY api ./api
COPY services ./services
COPY worker ./worker
COPY compositor ./compositor
COPY cli ./cli
COPY scenes ./scenes
RUN pip install --no-deps .

RUN useradd --create-home --uid 1000 pssfarm && mkdir -p /data && chown pssfarm /data
USER pssfarm
VOLUME ["/data"]

ENTRYPOINT ["pssfarm"]
CMD ["worker"]
