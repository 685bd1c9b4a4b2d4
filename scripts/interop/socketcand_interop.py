#!/usr/bin/env python3
"""python-can against the project's socketcand hub and client.

Run by scripts/interop.sh, which starts the hub (with a candump log) and the
Rust peer (bus/examples/interop_peer.rs) first. This script:

1. connects with python-can's socketcand interface (channel "vcan0") and
   sends GO (0x7E0 "GO");
2. receives the frames the Rust peer sends (TO_PYTHON, except the remote
   frame, which python-can's socketcand client cannot represent and skips)
   and checks ids, extended flags, DLCs and data (SYNC without data included);
3. sends FROM_PYTHON (python-can spells < send > in its own way: lower-case
   hex without zero padding) and waits for the peer's DONE (0x7E1, 00 = all
   of them arrived intact);
4. reads the hub's candump log with python-can's CanutilsLogReader and checks
   that it holds exactly GO, TO_PYTHON, FROM_PYTHON and DONE, in order, with
   each sender's channel name as the interface.

Exits 0 when everything matched, 1 otherwise. The frame lists mirror
bus/examples/interop_peer.rs.
"""

import argparse
import logging
import sys
import time

import can

RUST_CHANNEL = "rustpeer"
PY_CHANNEL = "vcan0"


def frame(arbitration_id, data=b"", extended=False, remote=False, dlc=None):
    """A frame as a plain tuple: (id, extended, remote, dlc, data)."""
    data = bytes(data)
    return (arbitration_id, extended, remote, len(data) if dlc is None else dlc, b"" if remote else data)


GO = frame(0x7E0, b"GO")
DONE_OK = frame(0x7E1, b"\x00")

TO_PYTHON = [
    frame(0x080),
    frame(0x181, bytes.fromhex("10270000E8030000")),
    frame(0x60A, bytes.fromhex("4008100000000000")),
    frame(0x1ABCDEF0, b"\x01", extended=True),
    frame(0x00000123, b"\xff\x0a", extended=True),
    frame(0x701, remote=True, dlc=1),
    frame(0x7FF, bytes(8)),
    frame(0x000, b"\x01\x00"),
]

FROM_PYTHON = [
    frame(0x080),
    frame(0x18FF0102, b"\x0a\xff", extended=True),
    frame(0x581, bytes.fromhex("4300100092010200")),
    frame(0x00A, b"\x05"),
    frame(0x00000001, extended=True),
]


def as_tuple(msg):
    data = b"" if msg.is_remote_frame else bytes(msg.data or b"")
    return (msg.arbitration_id, bool(msg.is_extended_id), bool(msg.is_remote_frame), msg.dlc, data)


def show(t):
    ident = f"{t[0]:08X}" if t[1] else f"{t[0]:03X}"
    body = f"R{t[3]}" if t[2] else t[4].hex().upper()
    return f"{ident}#{body}"


def to_message(t):
    return can.Message(
        arbitration_id=t[0], is_extended_id=t[1], is_remote_frame=t[2], dlc=t[3], data=t[4]
    )


class Checker:
    def __init__(self):
        self.passed = 0
        self.failures = 0

    def check(self, what, ok, detail=""):
        print(f"{'ok  ' if ok else 'FAIL'} {what}{': ' + detail if detail else ''}", flush=True)
        if ok:
            self.passed += 1
        else:
            self.failures += 1


def recv_frame(bus, deadline):
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
        if msg is not None:
            return msg
    return None


def read_log(path, expected_count, timeout_s):
    """The log is flushed as the hub goes; poll until it has every line."""
    deadline = time.monotonic() + timeout_s
    while True:
        with can.CanutilsLogReader(path) as reader:
            messages = list(reader)
        if len(messages) >= expected_count or time.monotonic() > deadline:
            return messages
        time.sleep(0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--log", required=True, help="the hub's candump -L log")
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    c = Checker()

    bus = can.Bus(interface="socketcand", host=args.host, port=args.port, channel=PY_CHANNEL)
    try:
        bus.send(to_message(GO))
        deadline = time.monotonic() + args.timeout
        for want in [t for t in TO_PYTHON if not t[2]]:
            msg = recv_frame(bus, deadline)
            if msg is None:
                c.check(f"receive {show(want)}", False, "nothing arrived")
                break
            got = as_tuple(msg)
            c.check(f"receive {show(want)}", got == want, f"got {show(got)}")
            c.check(f"timestamp of {show(want)}", msg.timestamp > 1.6e9, str(msg.timestamp))

        for t in FROM_PYTHON:
            bus.send(to_message(t))
        msg = recv_frame(bus, time.monotonic() + args.timeout)
        c.check(
            "Rust peer received every python frame intact (DONE 00)",
            msg is not None and as_tuple(msg) == DONE_OK,
            "got " + (show(as_tuple(msg)) if msg is not None else "nothing"),
        )
    finally:
        bus.shutdown()

    expected = (
        [(GO, PY_CHANNEL)]
        + [(t, RUST_CHANNEL) for t in TO_PYTHON]
        + [(t, PY_CHANNEL) for t in FROM_PYTHON]
        + [(DONE_OK, RUST_CHANNEL)]
    )
    logged = read_log(args.log, len(expected), args.timeout)
    c.check("candump log line count", len(logged) == len(expected), f"{len(logged)} of {len(expected)}")
    for (want, channel), msg in zip(expected, logged):
        got = as_tuple(msg)
        c.check(
            f"log has {channel} {show(want)}",
            got == want and msg.channel == channel and msg.timestamp > 1.6e9,
            f"got {msg.channel} {show(got)} at {msg.timestamp}",
        )
    stamps = [m.timestamp for m in logged]
    c.check("log timestamps do not go backwards", stamps == sorted(stamps))

    print(f"interop: {c.passed} passed, {c.failures} failed", flush=True)
    return 1 if c.failures else 0


if __name__ == "__main__":
    sys.exit(main())
