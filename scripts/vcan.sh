#!/usr/bin/env bash
# Run a command with a real Linux SocketCAN interface vcan0 up.
#
#   scripts/vcan.sh COMMAND [ARG...]
#
# Where the running kernel has vcan (a usual Linux laptop: `modprobe vcan`
# works, or vcan0 already exists) vcan0 is created natively and COMMAND runs
# here. Where it does not (kernels built without CAN, as on the CI machines),
# a Debian kernel is booted under qemu with virtme-ng, sharing this machine's
# file system read-only, and COMMAND runs inside the guest as root with vcan0
# up. The guest's exit code is COMMAND's.
#
# In the guest: the repository is at the same path, read-only, except the
# output folder $VCAN_OUT (default: out/vcan), which is writable and shared
# back. PATH has no cargo: build everything on the host first and run the
# binaries by path. Set VCAN_FORCE_VM=1 to use the VM even where vcan exists.
#
# Set-up it does itself (as root, on Debian): qemu-system-x86, a Debian
# kernel with the vcan module, busybox-static, can-utils, kmod, iproute2,
# tshark (the guest dissects the main job's capture), and virtme-ng (PyPI) in
# .venv-vng.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
[ $# -ge 1 ] || { echo "usage: scripts/vcan.sh COMMAND [ARG...]" >&2; exit 2; }
out=${VCAN_OUT:-$repo/out/vcan}
mkdir -p "$out"
out=$(cd "$out" && pwd)

native_vcan() {
    [ "${VCAN_FORCE_VM:-0}" = 1 ] && return 1
    if ip link show vcan0 >/dev/null 2>&1; then
        ip link set up vcan0 2>/dev/null || true
        return 0
    fi
    modprobe vcan 2>/dev/null || return 1
    ip link add dev vcan0 type vcan 2>/dev/null || true
    ip link set up vcan0
}

if native_vcan; then
    echo "vcan.sh: native vcan0 on kernel $(uname -r)" >&2
    export VCAN_OUT="$out"
    exec "$@"
fi

# --- the VM path ------------------------------------------------------------
need_pkgs=()
command -v qemu-system-x86_64 >/dev/null || need_pkgs+=(qemu-system-x86)
ls /boot/vmlinuz-* >/dev/null 2>&1 || need_pkgs+=(linux-image-amd64)
dpkg -s busybox-static >/dev/null 2>&1 || need_pkgs+=(busybox-static)
command -v candump >/dev/null || need_pkgs+=(can-utils)
command -v modprobe >/dev/null || need_pkgs+=(kmod)
command -v ip >/dev/null || need_pkgs+=(iproute2)
command -v tshark >/dev/null || need_pkgs+=(tshark)
if [ ${#need_pkgs[@]} -gt 0 ]; then
    echo "vcan.sh: installing ${need_pkgs[*]} (about a minute)" >&2
    t0=$SECONDS
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
    echo "vcan.sh: install step: apt packages in $((SECONDS - t0)) s" >&2
else
    echo "vcan.sh: install step: apt packages already installed (0 s)" >&2
fi
venv=$repo/.venv-vng
if [ ! -x "$venv/bin/vng" ]; then
    echo "vcan.sh: installing virtme-ng into $venv" >&2
    t0=$SECONDS
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q 'virtme-ng==1.42'
    echo "vcan.sh: install step: virtme-ng in $((SECONDS - t0)) s" >&2
else
    echo "vcan.sh: install step: virtme-ng already installed (0 s)" >&2
fi
export PATH="$venv/bin:$PATH"   # vng calls virtme-run

kernel=$(ls /boot/vmlinuz-* | sort -V | tail -n 1)
modver=${kernel#/boot/vmlinuz-}
[ -d "/lib/modules/$modver" ] || { echo "vcan.sh: no modules for $kernel" >&2; exit 1; }

# /dev/kvm may be a paravirtual device that hangs ordinary guests: use KVM
# only when the real kvm_intel or kvm_amd module is loaded.
accel=(--disable-kvm)
if grep -qE '^kvm_(intel|amd) ' /proc/modules 2>/dev/null; then accel=(); fi

guest=$out/.guest.sh
{
    echo '#!/bin/sh'
    echo 'set -e'
    echo 'modprobe vcan'
    echo 'ip link add dev vcan0 type vcan'
    echo 'ip link set up vcan0'
    printf 'export HOME=%q PATH=%q VCAN_OUT=%q VCAN_GUEST=1\n' "$HOME" "/usr/sbin:/usr/bin:/sbin:/bin" "$out"
    printf 'cd %q\n' "$PWD"
    printf 'exec'; printf ' %q' "$@"; echo
} > "$guest"
chmod +x "$guest"

echo "vcan.sh: booting $kernel under qemu (${accel[*]:-kvm}) for: $*" >&2
# qemu reopens its stdout with O_TRUNC: pipe through cat so a log file that
# the caller redirects to is not clobbered.
set +e
timeout "${VCAN_TIMEOUT:-1800}" vng "${accel[@]}" --force-9p --run "$kernel" --user root \
    --cpus 2 --memory "${VCAN_MEMORY:-2G}" --rwdir "$out" --exec "$guest" 2>&1 | cat
rc=${PIPESTATUS[0]}
set -e
[ "$rc" = 124 ] && echo "vcan.sh: the VM timed out" >&2
exit "$rc"
