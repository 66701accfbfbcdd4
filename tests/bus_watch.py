"""A watcher of a run's progress for the multi-host tests, run inside a host's namespace.

``python tests/bus_watch.py --connect tls/HUB:PORT --run RUN --tls-ca CA --tls-cert C
--tls-key K`` opens a Zenoh client session of its own (with its host's certificate), prints
``up`` once subscribed, then one line per ``ctl/frame_done`` (``frame K t=S missing=[..]``)
and per ``ctl/dropped`` (``dropped node M frame K reason R t=S``), with ``t`` in seconds on
this process's monotonic clock, and ``shutdown`` at the end of the run. It is not a process
of the run: it publishes nothing, so the run's bytes are the same with or without it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from crn_hil.io.bus.security import Credentials, Tls
from crn_hil.io.bus.transport import ZenohTransport


def main() -> None:
    ap = argparse.ArgumentParser()
    for opt in ("--connect", "--run", "--tls-ca", "--tls-cert", "--tls-key"):
        ap.add_argument(opt, required=True)
    a = ap.parse_args()
    creds = Credentials(tls=Tls(Path(a.tls_ca), Path(a.tls_cert), Path(a.tls_key)))
    with ZenohTransport("watch", connect=a.connect, creds=creds) as t:
        for name in ("frame_done", "dropped", "shutdown"):
            t.subscribe(f"crn/{a.run}/ctl/{name}")
        print("up", flush=True)
        while True:
            msg = t.recv(1.0)
            if msg is None:
                continue
            name, d = msg.key.rsplit("/", 1)[1], json.loads(msg.payload)
            now = f"t={time.monotonic():.3f}"
            if name == "frame_done":
                print(f"frame {d['frame']} {now} missing={d['missing']}", flush=True)
            elif name == "dropped":
                print(f"dropped node {d['node']} frame {d['frame']} reason {d['reason']} {now}",
                      flush=True)  # fmt: skip
            else:
                print("shutdown", flush=True)
                return


if __name__ == "__main__":
    main()
