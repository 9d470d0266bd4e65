#!/bin/sh
# The training cluster for real, on one machine: dockerd (started here when none answers, and
# stopped again), the base image without a registry (deploy/docker/build-base.sh, reused when present),
# the image, credentials (lookout secrets init), then with Compose (v2 `docker compose` or v1.29
# `docker-compose`):
#   1. 2 actors under `up --exit-code-from learner`: 0, summary.json, actor ids 0 and 1,
#      published == accepted; the viewer's page and data ports answer on 127.0.0.1;
#   2. 3 actors (--scale actor=3); clients without credentials are refused on the router's
#      published port; a kill -9 of the learner's process: restarted, it resumes
#      from its checkpoint and ends the run with exit 0, actor ids 0, 1, 2;
#   3. 2 actors, `compose stop learner` (a manual stop, not restarted): the actors stop stepping
#      after actor.learner_absent_s (5 s here); `compose start learner`: it resumes, exit 0;
# then `down -v`. Run as root from the repo; .ci/run runs it (after deploy/docker/engine.sh install).
# Actor ids come from --id auto (claimed in the shared run dir) in every run.
#   deploy/docker/cluster-smoke.sh
#   TORCH_INDEX_URL=https://pypi.org/simple EXTRA_CA_CERT_FILE=proxy-ca.pem deploy/docker/cluster-smoke.sh
# An engine that answers is used as it is; otherwise one is started (engine.sh, data under
# ENGINE_DIR, kept for the next run's cache) and stopped at the end.
set -eu
REPO=$(cd "$(dirname "$0")/../.." && pwd)
WORK=${WORK:-/tmp/lookout-cluster-smoke}
STEPS=${STEPS:-3000}
ENGINE_DIR=${ENGINE_DIR:-/var/tmp/lookout-docker}
mkdir -p "$WORK"
STARTED_ENGINE=
cleanup() {
  [ -n "${COMPOSE_UP:-}" ] && $COMPOSE down -v >/dev/null 2>&1 || true
  [ -z "$STARTED_ENGINE" ] || "$REPO/deploy/docker/engine.sh" stop "$ENGINE_DIR"
}
trap cleanup EXIT
if ! docker info >/dev/null 2>&1; then
  "$REPO/deploy/docker/engine.sh" start "$ENGINE_DIR"
  STARTED_ENGINE=1
fi
# where download.pytorch.org is unreachable, PyPI's torch (the CUDA build: a far larger image)
if [ -z "${TORCH_INDEX_URL:-}" ] && ! curl -fsS -m 10 -o /dev/null https://download.pytorch.org/whl/cpu/torch/ 2>/dev/null; then
  echo "download.pytorch.org unreachable: torch from https://pypi.org/simple"
  TORCH_INDEX_URL=https://pypi.org/simple
fi
# the CAs this host added to its store (Debian: /usr/local/share/ca-certificates), e.g. a
# TLS-intercepting proxy's, are trusted by pip in the build stage too
if [ -z "${EXTRA_CA_CERT_FILE:-}" ] && ls /usr/local/share/ca-certificates/*.crt >/dev/null 2>&1; then
  EXTRA_CA_CERT_FILE=$WORK/extra-ca.pem
  cat /usr/local/share/ca-certificates/*.crt >"$EXTRA_CA_CERT_FILE"
fi
"$REPO/deploy/docker/build-base.sh"
t0=$(date +%s)
set -- --build-arg "EXTRA_CA_CERT=$([ -z "${EXTRA_CA_CERT_FILE:-}" ] || cat "$EXTRA_CA_CERT_FILE")"
[ -z "${TORCH_INDEX_URL:-}" ] || set -- "$@" --build-arg "TORCH_INDEX_URL=$TORCH_INDEX_URL"
[ -z "${PIP_INDEX_URL:-}" ] || set -- "$@" --build-arg "PIP_INDEX_URL=$PIP_INDEX_URL"
docker build -q -t lookout:latest "$@" "$REPO"
echo "image built in $(( $(date +%s) - t0 )) s: $(docker image inspect -f '{{.Size}}' lookout:latest) bytes"

# credentials by the image's own `lookout secrets init` (nothing needs to be installed on the host),
# the compose mounts owned by the image's user
rm -rf "$WORK/secrets"
mkdir -p "$WORK/secrets"
docker run --rm --user 0 -v "$WORK/secrets:/out" lookout:latest secrets init /out/s --actors 3 >/dev/null
mv "$WORK/secrets/s" "$WORK/secrets.new" && rmdir "$WORK/secrets" && mv "$WORK/secrets.new" "$WORK/secrets"
chown -R 1000:1000 "$WORK/secrets/compose"
if docker compose version >/dev/null 2>&1; then DC="docker compose"; else DC=docker-compose; fi
PROJECT=lookoutsmoke
export LOOKOUT_MIN_UPDATES=20 LOOKOUT_SECRETS="$WORK/secrets" LOOKOUT_ROUTER_PORT=127.0.0.1:${ROUTER_PORT:-17447} LOOKOUT_ENVS_PER_ACTOR=2
COMPOSE="$DC -p $PROJECT -f $REPO/compose.yaml"
# NETWORK=host (default): every container on the host's network, every connection on 127.0.0.1
# (compose.yaml turned by the image's `python -m lookout.deploy.compose host-network`);
# NETWORK=compose: the compose network, as users run it
if [ "${NETWORK:-host}" = host ]; then
  export LOOKOUT_HOST_PORT=${ROUTER_PORT:-17447}
  docker run --rm -v "$REPO/compose.yaml:/compose.yaml:ro" --entrypoint python lookout:latest \
    -m lookout.deploy.compose host-network --file /compose.yaml >"$WORK/compose.hostnet.yaml"
  COMPOSE="$DC -p $PROJECT --project-directory $REPO -f $WORK/compose.hostnet.yaml"
fi
COMPOSE_UP=1

summary() {  # run name, expected actor ids
  docker run --rm -v "${PROJECT}_runs:/runs" --entrypoint python lookout:latest -c "
import json, sys
s = json.load(open('/runs/$1/summary.json'))
print({k: s[k] for k in ('env_steps', 'transitions_published', 'transitions_accepted', 'seq_gaps', 'updates', 'wall_seconds')}, sorted(s['actors']))
assert sorted(s['actors']) == '$2'.split(), s['actors']
assert s['env_steps'] >= int('$3') and s['updates'] > 0
if '$4' == 'exact': assert s['transitions_published'] == s['transitions_accepted'] > 0
# what was lost is what the counted sequence gaps account for (at most one batch of 32 each)
lost = s['transitions_published'] - s['transitions_accepted'] - s['transitions_rejected']
assert 0 <= lost <= 32 * s['seq_gaps'], (lost, s['seq_gaps'])
"
}
wait_log() {  # container, text, seconds: until the container's log holds the text
  i=0
  until docker logs "$1" 2>&1 | grep -q "$2"; do
    i=$((i + 1)); [ $i -lt "$3" ] || { echo "no '$2' in $1's log after $3 s"; return 1; }; sleep 1
  done
}
learner_exit() {  # once it has stopped for good (a kill -9 is restarted by on-failure first)
  id=$($COMPOSE ps -q learner); i=0
  until [ "$(docker inspect -f '{{.State.Status}}' "$id")" = exited ]; do
    i=$((i + 1)); [ $i -lt 600 ] || return 1; sleep 1
  done
  docker inspect -f '{{.State.ExitCode}}' "$id"
}

echo "== 1: 2 actors, $STEPS env steps, up --exit-code-from learner"
rc=0
LOOKOUT_RUN_NAME=two LOOKOUT_ENV_STEPS=$STEPS $COMPOSE up --no-build --exit-code-from learner router learner actor \
  >"$WORK/up-two.log" 2>&1 || rc=$?
echo "compose up returned $rc (the learner's exit code)"
[ "$rc" = 0 ] || { tail -40 "$WORK/up-two.log"; exit 1; }
summary two "0 1" "$STEPS" exact
# the viewer on run 1's recording, as a browser on this host reaches it: the page on 9090, and
# the data it names (rerun+http://localhost:9876/proxy) on 9876
LOOKOUT_RUN_NAME=two $COMPOSE --profile viewer up -d --no-deps viewer
i=0; until curl -fsS -m 5 -o "$WORK/viewer.html" http://127.0.0.1:9090/ && python3 -c "
import socket; socket.create_connection(('127.0.0.1', 9876), timeout=2).close()" 2>/dev/null; do
  i=$((i + 1)); [ $i -lt 60 ] || { $COMPOSE logs viewer | tail -20; exit 1; }; sleep 1
done
grep -qi rerun "$WORK/viewer.html"
$COMPOSE logs --no-color viewer 2>&1 | grep -o "connect at [^ ]*" | head -1
$COMPOSE --profile viewer rm -sf viewer >/dev/null
echo "viewer: page and data ports answer on 127.0.0.1"

echo "== 2: 3 actors, learner kill -9 and resume"
STEPS2=$((STEPS * 40))  # long enough that the run is still going at the kill below
LOOKOUT_RUN_NAME=three LOOKOUT_ENV_STEPS=$STEPS2 $COMPOSE up -d --no-build --scale actor=3 router learner actor
lid=$($COMPOSE ps -q learner)
wait_log "$lid" "checkpoint ckpt-" 120
# kill -9 right after the first checkpoint, before anything else: the run must still be going
# (the router check below takes seconds, in which an idle machine finished the whole run)
[ "$(docker inspect -f '{{.State.Status}}' "$lid")" = running ] || { echo "the learner ended before the kill"; exit 1; }
docker exec "$lid" python -c "
import os
for p in os.listdir('/proc'):
    if p.isdigit() and int(p) not in (1, os.getpid()):
        a = open(f'/proc/{p}/cmdline', 'rb').read().split(b'\0')
        if b'learner' in a and b'lookout.cli' in a:
            os.kill(int(p), 9)
"
# the router's published port, from this host, without credentials: no way in, so no subscribing
# and no putting (plain TCP; TLS that trusts the CA but presents no client certificate)
docker run --rm --network host --user 0 -v "$WORK/secrets/ca.pem:/ca.pem:ro" --entrypoint python lookout:latest -c "
import json, zenoh
from lookout import auth
from lookout.transport import ZenohBus
port = ${ROUTER_PORT:-17447}
try:
    ZenohBus(f'tcp/127.0.0.1:{port}', timeout_s=3, creds=auth.Credentials()).close()
    raise SystemExit('a plain TCP client got in')
except ConnectionError:
    pass
conf = zenoh.Config()
conf.insert_json5('mode', '\"client\"')
conf.insert_json5('connect/endpoints', json.dumps([f'tls/127.0.0.1:{port}']))
conf.insert_json5('scouting/multicast/enabled', 'false')
conf.insert_json5('transport/link/tls', json.dumps({'root_ca_certificate': '/ca.pem'}))
try:
    zenoh.open(conf).close()
    raise SystemExit('a TLS client without a certificate got in')
except zenoh.ZError:
    pass
print('unauthenticated clients refused on the published port')
"
rc=$(learner_exit); echo "learner exit $rc, restarts $(docker inspect -f '{{.RestartCount}}' "$lid")"; [ "$rc" = 0 ]
docker logs "$lid" 2>&1 | grep "resumed from ckpt-"
summary three "0 1 2" "$STEPS2" gaps-allowed

echo "== 3: 2 actors, the learner stopped by hand for a while and started again"
export LOOKOUT_LEARNER_ABSENT_S=5
LOOKOUT_RUN_NAME=pause LOOKOUT_ENV_STEPS=$STEPS2 $COMPOSE up -d --no-build --scale actor=2 router learner actor
lid=$($COMPOSE ps -q learner)
wait_log "$lid" "checkpoint ckpt-" 120
$COMPOSE stop learner  # a manual stop: Docker restarts nothing
for a in $($COMPOSE ps -q actor); do  # each actor stops stepping once it misses the learner
  wait_log "$a" "not stepping until it is back" 60
done
echo "both actors stopped stepping without the learner"
$COMPOSE start learner
rc=$(learner_exit); echo "learner exit $rc"; [ "$rc" = 0 ]
docker logs "$lid" 2>&1 | grep "resumed from ckpt-"
summary pause "0 1" "$STEPS2" gaps-allowed
echo "cluster smoke: OK"
