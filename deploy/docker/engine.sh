#!/bin/sh
# A Docker engine for the cluster tests on a machine of this kind (Debian, root, no registry):
#   deploy/docker/engine.sh install      # apt-get install what the cluster and deploy tests need, if missing
#   deploy/docker/engine.sh start DIR    # dockerd on /var/run/docker.sock, data under DIR (kept: the image
#                                        # cache survives), pid in DIR/dockerd.pid; returns once it answers
#   deploy/docker/engine.sh stop DIR     # stops the dockerd that `start DIR` started (by its pid), only that one
# `start` does nothing when an engine already answers (and `stop` then leaves it alone).
set -eu
cmd=${1:-}
DIR=${2:-/var/tmp/lookout-docker}
case "$cmd" in
install)
  missing=
  for tool in docker:docker.io dockerd:docker.io docker-compose:docker-compose debootstrap:debootstrap \
    sshd:openssh-server rsync:rsync systemd-analyze:systemd; do
    command -v "${tool%%:*}" >/dev/null 2>&1 || [ -x "/usr/sbin/${tool%%:*}" ] || missing="$missing ${tool#*:}"
  done
  if [ -n "$missing" ]; then
    echo "engine.sh: installing$missing"
    export DEBIAN_FRONTEND=noninteractive
    apt-get -o Acquire::Retries=3 update -qq
    # shellcheck disable=SC2086
    apt-get -o Acquire::Retries=3 install -y -qq --no-install-recommends $missing iptables >/dev/null
  fi
  ;;
start)
  if docker info >/dev/null 2>&1; then
    echo "engine.sh: an engine already answers; using it"
    exit 0
  fi
  mkdir -p "$DIR"
  dockerd --data-root "$DIR/data" --exec-root "$DIR/exec" --pidfile "$DIR/dockerd.pid" \
    >"$DIR/dockerd.log" 2>&1 &
  echo $! >"$DIR/started.pid"
  i=0
  until docker info >/dev/null 2>&1; do
    i=$((i + 1))
    if [ $i -ge 60 ] || ! kill -0 "$(cat "$DIR/started.pid")" 2>/dev/null; then
      echo "engine.sh: dockerd did not answer within 60 s:"; tail -20 "$DIR/dockerd.log"; exit 1
    fi
    sleep 1
  done
  echo "engine.sh: dockerd $(cat "$DIR/started.pid") answers (data in $DIR/data)"
  ;;
stop)
  [ -f "$DIR/started.pid" ] || exit 0
  pid=$(cat "$DIR/started.pid")
  kill "$pid" 2>/dev/null || true
  i=0
  while kill -0 "$pid" 2>/dev/null && [ $i -lt 30 ]; do i=$((i + 1)); sleep 1; done
  kill -9 "$pid" 2>/dev/null || true
  rm -f "$DIR/started.pid"
  echo "engine.sh: dockerd $pid stopped"
  ;;
*)
  echo "usage: $0 install | start [DIR] | stop [DIR]" >&2
  exit 2
  ;;
esac
