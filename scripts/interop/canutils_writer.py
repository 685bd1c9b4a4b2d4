"""Write a candump -L log with python-can's own CanutilsLogWriter: CANopen
frames of every kind the gateway decodes, received (suffix R) and sent
(suffix T), a remote frame, an extended frame, an error frame and a CAN FD
frame. scripts/interop.sh then checks that `gateway decode` reads it with
no bad line.

Usage: canutils_writer.py OUT
"""
import sys

import can
from can.io.canutils import CanutilsLogWriter


def main() -> int:
    out = sys.argv[1]
    w = CanutilsLogWriter(out, channel="vcan0")
    t = 1_700_000_000.0
    frames = [
        dict(arbitration_id=0x000, data=bytes([0x01, 0x00]), is_rx=False),  # NMT start all
        dict(arbitration_id=0x080, data=b"", is_rx=False),  # SYNC
        dict(arbitration_id=0x201, data=bytes([0x0F, 0, 0x10, 0, 0, 0])),  # RPDO1
        dict(arbitration_id=0x181, data=bytes(range(8))),  # TPDO1
        dict(arbitration_id=0x281, data=bytes([0x37, 0x02, 0, 0, 0, 0, 0, 0])),  # TPDO2
        dict(arbitration_id=0x601, data=bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]), is_rx=False),  # SDO request
        dict(arbitration_id=0x581, data=bytes([0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0])),  # SDO response
        dict(arbitration_id=0x081, data=bytes([0x10, 0x23, 0x01, 0, 0, 0, 0, 0])),  # EMCY
        dict(arbitration_id=0x701, data=bytes([0x05])),  # heartbeat
        dict(arbitration_id=0x701, is_remote_frame=True),  # remote (node guarding)
        dict(arbitration_id=0x1234567, data=bytes([1]), is_extended_id=True),
        dict(arbitration_id=0, is_error_frame=True, data=bytes(8)),
        dict(arbitration_id=0x181, is_fd=True, bitrate_switch=True, data=bytes(range(12))),
    ]
    for k, f in enumerate(frames):
        f.setdefault("is_extended_id", False)
        f.setdefault("is_rx", True)
        w.on_message_received(can.Message(timestamp=t + k * 0.001, **f))
    w.stop()
    print(f"canutils_writer: {len(frames)} lines written with python-can {can.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
