#!/usr/bin/env python3
"""What a message and a wake-up cost between two processes on this machine.

    scripts/wakeup-pingpong.py [ROUND_TRIPS]      (default 20000)
    taskset -c 0 scripts/wakeup-pingpong.py       (both processes on one CPU)

A parent and a forked child pass 40 bytes back and forth ROUND_TRIPS times,
first over a Unix stream socket pair, then over loopback TCP with
TCP_NODELAY, each side blocking in recv (so every message wakes the other
process). Prints the mean round trip in µs for each. Run it with and
without `taskset -c 0` to see a cross-CPU wake-up against a same-CPU one
(BENCHMARKS.md, "The plant link without idle wake-ups").
"""

import os
import socket
import sys
import time


def round_trip_us(a, b, n):
    pid = os.fork()
    if pid == 0:
        for _ in range(n):
            b.send(b.recv(64))
        os._exit(0)
    msg = b"x" * 40
    t = time.perf_counter()
    for _ in range(n):
        a.send(msg)
        a.recv(64)
    dt = time.perf_counter() - t
    os.waitpid(pid, 0)
    return dt / n * 1e6


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    print(f"unix stream: {round_trip_us(a, b, n):.1f} µs a round trip")
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    a = socket.create_connection(listener.getsockname())
    b, _ = listener.accept()
    for s in (a, b):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    print(f"loopback TCP: {round_trip_us(a, b, n):.1f} µs a round trip")


if __name__ == "__main__":
    main()
