# Lookout training cluster: a Zenoh router, the learner and N actor replicas (one image, Dockerfile).
#   lookout secrets init secrets/ --actors 2        # once: credentials (docs/security.md)
#   docker compose up --build                       # router, learner, 2 actors (project: this folder's name)
#   LOOKOUT_ACTORS=4 docker compose up -d           # 4 actors (also sizes the epsilon ladder)
#   docker compose --profile viewer up              # + rerun web viewer: http://127.0.0.1:9090
# Every setting goes through the one config as LOOKOUT_<SECTION>__<FIELD> variables.
# Zenoh: explicit TCP endpoints only (tcp/router:7447 inside the compose network; the router's port
# is published so actors on other hosts can join with tcp/<this host>:7447); multicast scouting is
# disabled by lookout.transport in every process. See README "Deploy and the training cluster".
# Authentication: each service mounts only its own credentials, read-only at /secrets, from
# ${LOOKOUT_SECRETS:-./secrets}/compose/<service>/ (written by `lookout secrets init`; never in the
# image); with them every connection is mutual TLS (tls/router:7447) and the router enforces each
# identity's rights. Valid for Compose v2 and v1.29 (no top-level `name:`: v1 rejects it;
# `docker compose -p NAME` names the project).

x-lookout: &lookout
  image: lookout:latest
  build: .
  init: true
  volumes:
    - runs:/runs

x-env: &env
  LOOKOUT_TRANSPORT__ROUTER_ENDPOINT: tcp/router:7447
  LOOKOUT_RUN__NAME: ${LOOKOUT_RUN_NAME:-cluster}
  LOOKOUT_RUN__RUN_DIR: /runs/${LOOKOUT_RUN_NAME:-cluster}
  LOOKOUT_RUN__ENV_STEPS: ${LOOKOUT_ENV_STEPS:-20000}
  LOOKOUT_RUN__SEED: ${LOOKOUT_SEED:-0}
  LOOKOUT_ENV__TASK: ${LOOKOUT_TASK:-seek}
  LOOKOUT_LEARNER__ALGORITHM: ${LOOKOUT_ALGORITHM:-double_dqn}
  LOOKOUT_ACTOR__NUM_ACTORS: ${LOOKOUT_ACTORS:-2}
  LOOKOUT_ACTOR__ENVS_PER_ACTOR: ${LOOKOUT_ENVS_PER_ACTOR:-4}
  LOOKOUT_ACTOR__LEARNER_ABSENT_S: ${LOOKOUT_LEARNER_ABSENT_S:-30}
  LOOKOUT_LEARNER__MIN_UPDATES: ${LOOKOUT_MIN_UPDATES:-0}
  LOOKOUT_SECURITY__SECRETS_DIR: /secrets

services:
  router:
    <<: *lookout
    # listens on 0.0.0.0 inside its container: mutual TLS + access control from its credentials
    # (ca.pem, router.pem/.key, identities.json); it refuses to start without them
    command: ["router", "--secrets", "/secrets"]
    volumes:
      - runs:/runs
      - ${LOOKOUT_SECRETS:-./secrets}/compose/router:/secrets:ro
    environment:
      LOOKOUT_TRANSPORT__ROUTER_ENDPOINT: tcp/0.0.0.0:7447
    ports:
      - "${LOOKOUT_ROUTER_PORT:-7447}:7447"
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-m", "lookout.deploy.health", "tcp", "127.0.0.1:7447"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 10s

  learner:
    <<: *lookout
    command: ["learner"]
    volumes:
      - runs:/runs
      - ${LOOKOUT_SECRETS:-./secrets}/compose/learner:/secrets:ro
    environment:
      <<: *env
      # a restarted learner continues from its latest checkpoint (a fresh run dir starts fresh)
      LOOKOUT_RUN__RESUME: "true"
    depends_on:
      router:
        condition: service_healthy
    # exits 0 when run.env_steps is reached (summary.json written): not restarted then
    restart: on-failure
    # a stop (docker stop, or `up --exit-code-from learner` once the actors end) drains, checkpoints
    # and writes the summary before it exits 0: give it the time
    stop_grace_period: 60s
    healthcheck:
      test: ["CMD", "python", "-m", "lookout.deploy.health", "fresh", "/runs/${LOOKOUT_RUN_NAME:-cluster}/metrics.jsonl", "--max-age", "30"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 60s

  actor:
    <<: *lookout
    # replicas share this command: --id auto claims the lowest id that no live actor holds in the
    # run dir on the shared `runs` volume (an flock per id, lookout/replica.py)
    command: ["actor", "--id", "auto"]
    # one mount for all replicas: ca.pem and every actor-K pair (each replica presents its own id's)
    volumes:
      - runs:/runs
      - ${LOOKOUT_SECRETS:-./secrets}/compose/actor:/secrets:ro
    environment:
      <<: *env
    deploy:
      replicas: ${LOOKOUT_ACTORS:-2}
    depends_on:
      router:
        condition: service_healthy
      learner:
        condition: service_started
    restart: on-failure
    healthcheck:
      test: ["CMD", "python", "-m", "lookout.deploy.health", "tcp", "router:7447"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 30s

  viewer:
    <<: *lookout
    profiles: ["viewer"]
    entrypoint: ["rerun"]
    # the page (9090) tells the browser to fetch the data from rerun+http://localhost:9876/proxy:
    # both ports are published, on the host's loopback only (nothing here authenticates; from
    # another machine: ssh -L 9090:localhost:9090 -L 9876:localhost:9876 <this host>)
    command:
      ["--serve-web", "--web-viewer-port", "9090", "--port", "9876", "/runs/${LOOKOUT_RUN_NAME:-cluster}/recording.rrd"]
    ports:
      - "${LOOKOUT_VIEWER_HOST:-127.0.0.1}:9090:9090"
      - "${LOOKOUT_VIEWER_HOST:-127.0.0.1}:9876:9876"
    depends_on:
      learner:
        condition: service_healthy
    restart: on-failure
    healthcheck:
      test: ["CMD", "python", "-m", "lookout.deploy.health", "tcp", "127.0.0.1:9090", "127.0.0.1:9876"]
      interval: 10s
      timeout: 3s
      retries: 3

volumes:
  runs:
