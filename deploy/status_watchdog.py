"""``python -m lookout.deploy.status_watchdog --robot-id R [config flags] -- CMD...``: systemd's watchdog
for a process that does not speak the notify protocol itself (the bridge).

It runs CMD as its child and watches ``robot/<id>/bridge/status``: READY=1 on the first fresh
status, WATCHDOG=1 while fresh ones keep coming. A bridge whose loop freezes stops its status, so
systemd (``WatchdogSec=``) kills the unit and ``Restart=on-failure`` starts it again. The wrapper
passes SIGINT / SIGTERM on and exits with the child's exit code.
"""

from __future__ import annotations

import argparse
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

from lookout import codec, keys
from lookout.deploy.systemd import Watchdog, sd_notify
from lookout.messages import BridgeStatus
from lookout.transport import Latest, ZenohBus

log = logging.getLogger("lookout.status_watchdog")


def main(argv: Sequence[str] | None = None) -> int:
    from lookout.flags import add_config_args, process_config, setup_logging

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        print("usage: python -m lookout.deploy.status_watchdog --robot-id R [config flags] -- CMD...", file=sys.stderr)
        return 2
    split = argv.index("--")
    p = argparse.ArgumentParser(prog="python -m lookout.deploy.status_watchdog")
    p.add_argument("--max-age", type=float, default=2.0, help="a status older than this does not count")
    add_config_args(p)
    args = p.parse_args(argv[:split])
    cfg = process_config("bridge", args)  # it runs in the bridge's unit, as the bridge's identity
    setup_logging("status-watchdog")
    robot_id = cfg.robot.robot_id  # --robot-id: the shared shortcut

    # the child first: no fork after the Zenoh session is open
    child = subprocess.Popen(argv[split + 1 :])
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _f: child.send_signal(s))
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    status_in = Latest()
    bus.subscribe(keys.robot_bridge_status(robot_id), status_in)
    watchdog, ready, state = Watchdog(), False, ""
    try:
        while child.poll() is None:
            item = status_in.take()
            if item is not None:
                try:
                    st = codec.decode(item[1], BridgeStatus, max_bytes=cfg.bridge.max_message_bytes)
                except codec.DecodeError as e:
                    log.warning("bad bridge status: %s", e)
                    st = None
                if st is not None and time.time() - st.stamp <= args.max_age:
                    if not ready:
                        watchdog.ready(f"bridge {st.state}")
                        ready = True
                    watchdog()
                    if st.state != state:
                        state = st.state
                        sd_notify(f"STATUS=bridge {state}" + (f": {st.fault}" if st.fault else ""))
            time.sleep(0.05)
    finally:
        bus.close()
        if child.poll() is None:
            child.terminate()
        rc = child.wait()
    log.info("bridge exited with %d", rc)
    return rc if rc >= 0 else 128 - rc


if __name__ == "__main__":
    sys.exit(main())
