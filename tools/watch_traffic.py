#!/usr/bin/env python3
"""Watch demine's live zenoh traffic from a non-Rust client.

Connects to a demine router (the base station's, by default
tcp/127.0.0.1:7447), subscribes to demine/**, decodes every CBOR payload and
prints one line per message. With --expect it exits 0 once it has seen every
listed message type, or 1 after --timeout seconds.

    python3 -m venv .venv && .venv/bin/pip install eclipse-zenoh cbor2
    .venv/bin/python tools/watch_traffic.py --connect tcp/127.0.0.1:7447
"""

import argparse
import json
import sys
import threading
import time

import cbor2
import zenoh


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--key", default="demine/**")
    ap.add_argument("--expect", default="", help="comma-separated message types to wait for, e.g. telemetry,detector_batch,alarm")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    expected = {t for t in args.expect.split(",") if t}
    seen: dict[str, str] = {}
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample: "zenoh.Sample") -> None:
        key = str(sample.key_expr)
        try:
            msg = cbor2.loads(sample.payload.to_bytes())
            kind = msg["type"]
            version = msg["v"]
        except Exception as e:  # a payload that is not demine CBOR
            print(f"{key}: undecodable payload: {e}", file=sys.stderr)
            return
        with lock:
            if kind not in seen:
                seen[kind] = key
                print(f"first {kind} (v{version}) on {key} encoding={sample.encoding}")
            if expected and expected.issubset(seen):
                done.set()
        if not args.quiet:
            body = msg.get("body", {})
            summary = {k: body[k] for k in list(body)[:6] if not isinstance(body[k], (list, dict))}
            print(f"{key} {kind} {summary}")

    with zenoh.open(conf) as session:
        session.declare_subscriber(args.key, on_sample)
        if expected:
            ok = done.wait(args.timeout)
            missing = sorted(expected - set(seen))
            if not ok:
                print(f"timed out; still missing: {', '.join(missing)}", file=sys.stderr)
                return 1
            print("received: " + ", ".join(f"{k} on {v}" for k, v in sorted(seen.items())))
            return 0
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    sys.exit(main())
