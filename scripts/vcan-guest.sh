#!/usr/bin/env bash
# Runs with vcan0 up (natively or inside the VM of scripts/vcan.sh); started
# by scripts/vcan-tests.sh, which builds everything first and writes
# $VCAN_OUT/env.sh. Exits non-zero on the first failing check.
set -euo pipefail
: "${VCAN_OUT:?run through scripts/vcan-tests.sh}"
# shellcheck disable=SC1091
. "$VCAN_OUT/env.sh"
cd "$REPO"
pass=0
check() { echo "vcan: PASS $*"; pass=$((pass + 1)); }

echo "vcan: kernel $(uname -r), $(ip -brief link show vcan0)"

# 1. The bus crate's SocketCAN tests: send, receive, timestamps, error frame.
BUS_TEST_SOCKETCAN=vcan0 "$BUS_TEST" --test-threads 1 2>&1 | tee "$VCAN_OUT/bus-tests.log"
check "bus crate SocketCAN tests"

# 2. python-can with interface="socketcan" and candump see the same frames as
#    the project's SocketCAN transport.
candump -L vcan0 > "$VCAN_OUT/python-can.candump" &
dump=$!
sleep 0.3
"$PYTHON" - <<'PY'
import can, time
with can.Bus(interface="socketcan", channel="vcan0") as b:
    b.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    b.send(can.Message(arbitration_id=0x601, data=bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]), is_extended_id=False))
    time.sleep(0.2)
PY
sleep 0.3
kill "$dump"; wait "$dump" 2>/dev/null || true
grep -q 'vcan0 080#$' "$VCAN_OUT/python-can.candump"
grep -q 'vcan0 601#4000100000000000' "$VCAN_OUT/python-can.candump"
check "python-can socketcan frames captured by candump -L"

# 3. The main job over vcan0 with candump listening: drive-sim up (plant and
#    four drives) and gateway run (bring-up, homing, calibration,
#    verification, the three controllers on a short path), then the capture
#    is read back by python-can and by gateway decode.
job=$VCAN_OUT/mainjob
mkdir -p "$job"
# A large socket buffer: under software emulation candump falls behind.
candump -L -r 16777216 vcan0 > "$job/bus.candump" &
dump=$!
# The ideal world (the rigid plant, exact sensors): this stage tests kernel
# SocketCAN, and at its 10 ms SYNC period (below) the homing seekers' gain
# tuned for the realistic world at 2 ms (homing.velocity kp 6) oscillates
# (seen: "drive 3: speed 49500 counts/s above the limit" 0.23 s into homing),
# so the job keeps kp 3, with which the ideal world homes at 10 ms; and the
# verification's final hold keeps kp 40, ki 200, kd 2: the tuned PI's gains
# it has by default (for the realistic world's stick-slip at 2 ms) are
# unstable at 10 ms (seen: "drive 1: speed -62213 counts/s above the limit"
# 0.25 s into the verification).
"$BIN/drive-sim" up --bus vcan0 --seed "${VCAN_SEED:-7}" --initial-pose random --ideal \
    --truth "$job/truth.csv" --calibration "$job/calibration.toml" > "$job/drive-sim.log" 2>&1 &
sim=$!
cleanup() { kill "$sim" "$dump" 2>/dev/null || true; wait "$sim" "$dump" 2>/dev/null || true; }
trap cleanup EXIT
for _ in $(seq 300); do [ -f "$job/calibration.toml" ] && break; sleep 0.1; done
# Under qemu's software emulation (TCG) a process can stall for longer than
# the default heartbeat consumer time (seen once with 350 ms: node 1 "lost"
# with the bus healthy) and, on a loaded host, longer than a 1 s TPDO wait
# (seen twice with every drive alive), so this run allows 2 s and 3 s (and
# the drives' RPDO event timer 5 s, which must exceed the TPDO wait, and 1 s
# for the other TPDOs of a SYNC once the first came). And the SYNC period is
# 10 ms instead of 2 ms (Ts stays 20 ms: two SYNCs per control sample; the
# rows at 2 and 4 ms, which need a multiple of the SYNC period, compute every
# SYNC, 10 ms):
# under emulation every cycle costs about the same wall time whatever its
# period, so the same sequence takes five times fewer cycles (546 s at 2 ms,
# 240 s at 5 ms). Over the hub on the host, seeds 1-7 at 10 ms all home and
# calibrate within the bounds (origin within reference + 1 count), and seed
# 7 gives the same origin errors at 5 and 10 ms to 0.02 count and MPC rms
# 1.164 mm at both. Everything else is the default.
sed -e 's/^heartbeat_timeout_ms = .*/heartbeat_timeout_ms = 2000/' \
    -e 's/^tpdo_timeout_ms = .*/tpdo_timeout_ms = 3000/' \
    -e 's/^tpdo_grace_ms = .*/tpdo_grace_ms = 1000/' \
    -e 's/^rpdo_event_timer_ms = .*/rpdo_event_timer_ms = 5000/' \
    -e 's/^sync_period_us = .*/sync_period_us = 10000/' \
    -e 's/^sample_period_us = [24]000$/sample_period_us = 10000/' \
    -e '/^\[homing.velocity\]$/,/^kp_nm_per_m_per_s/s/^kp_nm_per_m_per_s = .*/kp_nm_per_m_per_s = 3.0/' \
    -e '/^\[verification.tracking\]$/,/^torque_cap_nm/{s/^kp_nm_per_m = .*/kp_nm_per_m = 40.0/;s/^ki_nm_per_m_s = .*/ki_nm_per_m_s = 200.0/;s/^kd_nm_per_m_per_s = .*/kd_nm_per_m_per_s = 2.0/}' \
    "$REPO/gateway/config/default.toml" > "$job/gateway.toml"
grep -q '^tpdo_timeout_ms = 3000' "$job/gateway.toml"
grep -q '^sync_period_us = 10000' "$job/gateway.toml"
grep -q '^tpdo_grace_ms = 1000' "$job/gateway.toml"
grep -A1 '^\[homing.velocity\]$' "$job/gateway.toml" | grep -q '^kp_nm_per_m_per_s = 3.0'
grep -A1 '^\[calibration.approach_velocity\]$' "$job/gateway.toml" | grep -q '^kp_nm_per_m_per_s = 3.0'
grep -A1 '^\[verification.tracking\]$' "$job/gateway.toml" | grep -q '^kp_nm_per_m = 40.0'

started=$(date +%s)
# The path: scripts/vcan-path.ngc, a short one (software emulation is slow);
# the nine-segment path runs over the hub in the system tests and the demo.
# Only the mpc row: the PI rows' gains are tuned for their 2 ms period, which
# becomes the 10 ms SYNC period here.
if ! "$BIN/gateway" run --bus vcan0 --pace fast --config "$job/gateway.toml" \
    --path "$REPO/scripts/vcan-path.ngc" --rows mpc \
    --calibration-data "$job/calibration.toml" \
    --truth "$job/truth.csv" --report-dir "$job" > "$job/gateway.out" 2> "$job/gateway.log"; then
    tail -n 30 "$job/gateway.log" "$job/drive-sim.log"
    echo "vcan: FAIL gateway run over vcan0"
    exit 1
fi
echo "vcan: gateway run over vcan0 took $(( $(date +%s) - started )) s"
cleanup
trap - EXIT
check "gateway run over vcan0 (homing, calibration, verification, tracking with the mpc row)"

# The capture decoded by the project's own decoder, checked against
# python-can's reading of the same file.
"$BIN/gateway" decode "$job/bus.candump" > "$job/decoded.txt"
tail -n 40 "$job/decoded.txt"
"$PYTHON" "$REPO/scripts/interop/check_mainjob.py" "$job" --decoded "$job/decoded.txt" | tee "$job/check.log"
check "candump capture (python-can and gateway decode) and summary.json of the main job"

# The same capture as pcapng (gateway decode --pcapng), read by Debian's
# tshark with its CANopen dissector: every frame of the log, in order, with
# time, identifier and data, and the NMT, SDO, SYNC, PDO and heartbeat frames
# named (scripts/interop/check_pcapng.py; scripts/vcan.sh installs tshark).
command -v tshark >/dev/null || { echo "vcan: FAIL tshark missing (apt-get install tshark)"; exit 1; }
"$BIN/gateway" decode "$job/bus.candump" --pcapng "$job/bus.pcapng" > /dev/null
for sub in data canopen; do
    tshark -r "$job/bus.pcapng" -d "can.subdissector,$sub" -T fields -E separator='|' \
        -e frame.time_epoch -e can.id -e can.len -e data.data -e _ws.col.Info \
        > "$job/bus.$sub.tshark" 2> "$job/tshark.err" || { cat "$job/tshark.err"; exit 1; }
done
"$PYTHON" "$REPO/scripts/interop/check_pcapng.py" "$job/bus.candump" "$job/bus" | tee "$job/check-pcapng.log"
check "tshark reads the main job's capture as pcapng (gateway decode --pcapng)"

# 4. python-can with interface="socketcan" exchanging frames with a real drive
#    process on vcan0 (SDO reads of 0x1000/0x1018, an abort, heartbeats after
#    0x1017 := 100 ms), then the gateway's tools over SocketCAN: scan, monitor.
ex=$VCAN_OUT/exchange
mkdir -p "$ex"
"$BIN/drive-sim" up --bus vcan0 --seed 1 --initial-pose 0,0,0 \
    --calibration "$ex/calibration.toml" > "$ex/drive-sim.log" 2>&1 &
sim=$!
trap 'kill "$sim" 2>/dev/null || true; wait "$sim" 2>/dev/null || true' EXIT
for _ in $(seq 300); do [ -f "$ex/calibration.toml" ] && break; sleep 0.1; done
# The drives boot after the plant: wait for node 1's SDO server.
for _ in $(seq 50); do
    "$BIN/gateway" sdo --bus vcan0 read 1 0x1000 > /dev/null 2>&1 && break
    sleep 0.2
done
"$PYTHON" "$REPO/scripts/interop/drive_exchange.py" --interface socketcan --channel vcan0 --node 1 \
    | tee "$ex/python-can.log"
check "python-can socketcan: SDO and heartbeats with a drive process on vcan0"
# A 1 s SDO timeout (the default is 100 ms): under software emulation two of
# the four drive processes once answered later than 100 ms.
"$BIN/gateway" scan --bus vcan0 --nodes 1-8 --timeout 1s | tee "$ex/scan.txt"
grep -q '4 node(s) found of 8 asked' "$ex/scan.txt"
[ "$(grep -c '0x00020192 (CiA 402 drive)' "$ex/scan.txt")" = 4 ]
check "gateway scan over vcan0: four CiA 402 drives"
"$BIN/gateway" monitor --bus vcan0 --duration 3s > "$ex/monitor.txt" &
mon=$!
sleep 1
"$BIN/gateway" sdo --bus vcan0 write 2 0x1017 100 --type u16
wait "$mon"
tail -n 12 "$ex/monitor.txt"
grep -q 'SDO client->server node 2: write producer heartbeat time 0x1017:0x00 expedited 2 bytes 64 00 (0x0064) = 100 ms' "$ex/monitor.txt"
grep -q 'heartbeat node 2: pre-operational' "$ex/monitor.txt"
check "gateway monitor over vcan0 decodes an SDO write and the heartbeats it enables"
kill "$sim" 2>/dev/null || true; wait "$sim" 2>/dev/null || true
trap - EXIT

echo "vcan: $pass passed, 0 failed"
