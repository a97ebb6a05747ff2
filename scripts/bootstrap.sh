#!/usr/bin/env bash
# Idempotent set-up of a Debian 12 machine for Mirror Touch:
#   (a) system GL libraries for MuJoCo offscreen rendering (EGL, OSMesa fallback),
#       Debian's chromium for the browser tests of the demo pages (Playwright drives it),
#       and g++ for fast inference (torch.compile generates C++; Predictor(fast=True) and its tests),
#   (b) a virtual environment in .venv,
#   (c) the pinned CPU torch, then the project in editable mode with its dev extra.
#       torch==2.13.0 is the CPU build where the package index serves that build (as
#       this project's machines do); elsewhere set TORCH_INDEX_URL to an index that
#       holds torch-2.13.0+cpu (PyTorch's CPU wheel index, or a mirror of it), which
#       pip then prefers. A CUDA build, if one is installed anyway, is warned of.
# Step (c) is skipped while .venv/.bootstrap-stamp matches pyproject.toml's sha256,
# so a repeated run takes about a second.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PYTHON="${PYTHON:-python3}"
VENV="$ROOT/.venv"
STAMP="$VENV/.bootstrap-stamp"
TORCH_REQ="torch==2.13.0"   # keep in step with pyproject.toml
APT_PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 chromium g++ python3-venv)

log() { printf '[bootstrap] %s\n' "$*"; }

# Quiet pip. Two harmless notices are dropped; everything else (errors
# included) stays on stderr:
#  - pip -q still warns once per package for a configured index folder that
#    lacks that package ("... is ignored: it is neither a file nor a directory");
#  - setuptools' informational "Editable installation." notice, relayed by pip.
pip_q() {
    "$VENV/bin/python" -W 'ignore:Editable installation:UserWarning' -m pip "$@" -q \
        2> >(sed -u '/is ignored: it is neither a file nor a directory/d' >&2)
}

# ---- (a) system libraries --------------------------------------------------
if command -v dpkg-query >/dev/null 2>&1; then
    missing=()
    for pkg in "${APT_PKGS[@]}"; do
        status="$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)"
        [[ "$status" == "install ok installed" ]] || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        cmd="apt-get update && apt-get install -y --no-install-recommends ${missing[*]}"
        if [[ "$(id -u)" -eq 0 ]]; then
            log "installing system packages: ${missing[*]}"
            export DEBIAN_FRONTEND=noninteractive
            apt-get update -qq >/dev/null
            apt-get install -y -qq --no-install-recommends "${missing[@]}" \
                > /dev/null 2> >(sed -u '/^debconf: delaying package configuration/d' >&2)
        else
            log "WARNING: missing system packages: ${missing[*]}" >&2
            log "MuJoCo offscreen rendering and the browser tests need them; install them as root with:" >&2
            log "    sudo sh -c '$cmd'" >&2
        fi
    fi
else
    log "no dpkg here: make sure EGL/OSMesa libraries (${APT_PKGS[*]} on Debian) are installed"
fi

# ---- (b) virtual environment -----------------------------------------------
# A venv made without Debian's python3-venv has no pip: made again, not left broken.
if [[ -x "$VENV/bin/python" ]] && ! "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then
    log "$VENV has no working pip (made before python3-venv was installed?): making it again"
    rm -rf "$VENV"
fi
if [[ ! -x "$VENV/bin/python" ]]; then
    log "creating $VENV"
    "$PYTHON" -m venv "$VENV"
    pip_q install --upgrade pip
fi

# ---- (c) Python packages ---------------------------------------------------
want="$(sha256sum pyproject.toml | cut -d' ' -f1) $ROOT"
if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
    exit 0
fi
rm -f "$STAMP"
log "installing $TORCH_REQ (CPU build)"
pip_q install ${TORCH_INDEX_URL:+--extra-index-url "$TORCH_INDEX_URL"} "$TORCH_REQ"
log "installing the project: pip install -e '.[dev]'"
pip_q install -e '.[dev]'
# after the project's packages: torch imported before numpy is there warns "Failed to initialize NumPy"
if "$VENV/bin/python" -c 'import sys, torch; sys.exit(0 if torch.version.cuda else 1)'; then
    log "WARNING: pip installed a CUDA build of torch (several GB of NVIDIA libraries; it runs, on the CPU)." >&2
    log "For the CPU build set TORCH_INDEX_URL to an index holding torch-2.13.0+cpu and run: make distclean bootstrap" >&2
fi
printf '%s\n' "$want" > "$STAMP"
log "done"
