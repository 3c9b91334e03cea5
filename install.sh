#!/usr/bin/env bash
# Install the project into ./.venv from nothing. --browser also installs Debian's Chromium for the
# browser tests (needs root). Safe to run again: it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if [[ "${1:-}" == "--browser" ]] && ! command -v chromium >/dev/null; then
  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium
fi
[[ -x .venv/bin/python ]] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first, pinned to the build this machine kind has on disk; the project itself asks for torch>=2.4
if [[ "$(uname -m)" == "x86_64" ]]; then TORCH="torch==2.14.1 torchvision==0.29.1"; else TORCH="torch==2.9.1 torchvision==0.24.1"; fi
.venv/bin/python -c "import torch, torchvision" 2>/dev/null || .venv/bin/python -m pip install -q $TORCH
.venv/bin/python -m pip install -q -e '.[test]'
