#!/bin/sh
# Build the Dockerfile's default base image, lookout-base:bookworm, from Debian packages alone:
# debootstrap a minimal bookworm root with python3 (3.11), venv and CA certificates, and import it
# with `docker import` -- no image registry needed. Run as root (debootstrap) with dockerd up.
#   deploy/docker/build-base.sh [IMAGE] [MIRROR]
# e.g. deploy/docker/build-base.sh lookout-base:bookworm http://deb.debian.org/debian
set -eu
IMAGE=${1:-lookout-base:bookworm}
MIRROR=${2:-http://deb.debian.org/debian}
if docker image inspect "$IMAGE" >/dev/null 2>&1; then
  echo "$IMAGE exists (docker rmi $IMAGE to rebuild)"
  exit 0
fi
ROOT=$(mktemp -d /tmp/lookout-base.XXXXXX)
trap 'rm -rf "$ROOT"' EXIT
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$ROOT" "$MIRROR"
# apt lists, docs and man pages are not needed at run time
rm -rf "$ROOT"/var/lib/apt/lists/* "$ROOT"/var/cache/apt/*.bin "$ROOT"/usr/share/doc/* "$ROOT"/usr/share/man/*
tar -C "$ROOT" -c . | docker import \
  --change 'ENV LANG=C.UTF-8' \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'CMD ["/bin/sh"]' \
  - "$IMAGE"
echo "built $IMAGE"
