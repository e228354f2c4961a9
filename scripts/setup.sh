#!/usr/bin/env bash
# One-time set-up on a fresh machine: a virtual environment with tbro and all extras in .venv.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# torch first, pinned: 2.13.0 is the CPU wheel available offline; a bare `torch` pulls CUDA builds
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[navigation,dev,ray]"
