#!/usr/bin/env bash
# Creates the Python virtual environment used by the scripts under tools/ (fixture exporters,
# compatibility checks with the official Python tools). CI does not need it.
#   bash tools/setup_venv.sh            # numpy + nuscenes-devkit
#   TORCH=1 bash tools/setup_venv.sh    # also torch (CPU) and timm, for parity fixtures
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip
.venv/bin/pip install -q "nuscenes-devkit==1.2.0" pillow
if [ "${TORCH:-0}" = 1 ]; then
  .venv/bin/pip install -q --index-url https://download.pytorch.org/whl/cpu torch || .venv/bin/pip install -q torch
  .venv/bin/pip install -q timm safetensors
fi
echo "venv ready: $(pwd)/.venv"
