#!/usr/bin/env bash
# Create (idempotently) the project's Python venv at .venv and install the
# pinned Python packages the interop tests use: python-can (socketcand
# interface, candump log reader), canopen (EDS and DCF loading) and
# dcf-tools (Lely's EDS/DCF checker, dcfchk).
#
# Usage: scripts/python-env.sh        # prints the venv's python path last
# Needs: python3 with the venv module; network access to PyPI on first run only.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
PY_CAN_VERSION="4.6.1"
CANOPEN_VERSION="2.4.1"
DCF_TOOLS_VERSION="2.4.2"

if [ ! -x "$VENV/bin/python" ]; then
    t_venv=$SECONDS
    if ! python3 -m venv "$VENV" 2>/dev/null; then
        # Debian/Ubuntu ship venv without ensurepip unless python3-venv is installed.
        if command -v apt-get >/dev/null 2>&1; then
            apt-get install -y python3-venv >/dev/null || { apt-get update >/dev/null && apt-get install -y python3-venv >/dev/null; }
            rm -rf "$VENV"
            python3 -m venv "$VENV"
        else
            echo "python-env: python3 -m venv failed and apt-get is not available" >&2
            exit 1
        fi
    fi
    echo "python-env: install step: the venv in $((SECONDS - t_venv)) s" >&2
fi

want="python-can==$PY_CAN_VERSION canopen==$CANOPEN_VERSION dcf-tools==$DCF_TOOLS_VERSION"
have="$("$VENV/bin/python" -m pip freeze 2>/dev/null | tr '\n' ' ')"
missing=0
for req in $want; do
    case " $have " in
        *" $req "*) ;;
        *) missing=1 ;;
    esac
done
if [ "$missing" = 1 ]; then
    t0=$SECONDS
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check $want >&2
    echo "python-env: install step: $want in $((SECONDS - t0)) s" >&2
fi
echo "$VENV/bin/python"
