# One image for every role of the training cluster (router, learner, actor, viewer) and for tests.
#   deploy/docker/build-base.sh                      # once: lookout-base:bookworm from Debian packages
#   docker build -t lookout .                 docker run --rm lookout config --doc
# Nothing below names a registry or a package index: the base image and the indexes are build
# arguments (docs/deploy.md "The image"), e.g.
#   docker build --build-arg BASE_IMAGE=python:3.11-slim-bookworm -t lookout .
#   docker build --build-arg PIP_INDEX_URL=https://pypi.example/simple \
#     --build-arg TORCH_INDEX_URL=https://pypi.example/torch-cpu/simple -t lookout .
# The base needs python3 (3.11) with venv and ca-certificates; deploy/docker/build-base.sh makes one
# with debootstrap + docker import where no registry is reachable.
ARG BASE_IMAGE=lookout-base:bookworm

# --- build: a venv with CPU torch and the project ---
FROM ${BASE_IMAGE} AS build
ARG PIP_INDEX_URL=https://pypi.org/simple
ARG PIP_EXTRA_INDEX_URL=
# CPU torch (the cluster needs no GPU; the default index's Linux wheel pulls ~5 GB of CUDA)
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_VERSION=2.14.1
# a CA certificate (PEM text) to trust, for a TLS-intercepting proxy in front of the index:
#   --build-arg EXTRA_CA_CERT="$(cat proxy-ca.pem)"
ARG EXTRA_CA_CERT=
# Debian packages to compile wheels with, only where no wheel fits (build stage only)
ARG BUILD_PACKAGES=
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_INDEX_URL=${PIP_INDEX_URL}
RUN if [ -n "$BUILD_PACKAGES" ]; then apt-get update && apt-get install -y --no-install-recommends $BUILD_PACKAGES; fi
RUN python3 -m venv /opt/venv \
 && if [ -n "$EXTRA_CA_CERT" ]; then \
      cat /etc/ssl/certs/ca-certificates.crt > /opt/venv/ca-bundle.pem \
      && printf '%s\n' "$EXTRA_CA_CERT" >> /opt/venv/ca-bundle.pem \
      && /opt/venv/bin/pip config --site set global.cert /opt/venv/ca-bundle.pem; \
    fi \
 && if [ -n "$PIP_EXTRA_INDEX_URL" ]; then /opt/venv/bin/pip config --site set global.extra-index-url "$PIP_EXTRA_INDEX_URL"; fi
RUN /opt/venv/bin/pip install --index-url "$TORCH_INDEX_URL" "torch==${TORCH_VERSION}"
# the run-time dependencies from pyproject alone, so a change of the code rebuilds none of them
COPY pyproject.toml /tmp/pyproject.toml
RUN /opt/venv/bin/python -c "import tomllib; print('\n'.join(tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
 && /opt/venv/bin/pip install -r /tmp/requirements.txt

# --- the project itself: a small layer of its own on top ---
FROM build AS project
WORKDIR /opt/lookout
COPY pyproject.toml README.md ./
COPY lookout ./lookout
COPY envs ./envs
COPY actors ./actors
COPY learner ./learner
COPY bridge ./bridge
COPY deploy ./deploy
RUN /opt/venv/bin/pip install --no-deps --target /opt/project . && rm -rf /opt/project/bin \
 && cd / && PYTHONPATH=/opt/project /opt/venv/bin/python -c "import lookout.cli, lookout.actors.loop, zenoh, torchrl, pybullet"

# --- the image: the base + the venv + the project (no compilers, no build stage leftovers) ---
FROM ${BASE_IMAGE}
ENV PYTHONUNBUFFERED=1 PATH=/opt/venv/bin:$PATH
COPY --from=build /opt/venv /opt/venv
COPY --from=project /opt/project/ /opt/venv/lib/python3.11/site-packages/
# runs as an unprivileged user; the run dir is a volume; credentials are mounted per service
# read-only under /secrets (compose.yaml), never built into the image
RUN useradd --create-home --uid 1000 lookout && mkdir -p /runs && chown lookout /runs
USER lookout
# the rerun viewer would otherwise send usage analytics: nothing in the cluster talks beyond it
RUN rerun analytics disable >/dev/null
VOLUME ["/runs"]
EXPOSE 7447

ENTRYPOINT ["python", "-m", "lookout.cli"]
CMD ["--help"]
