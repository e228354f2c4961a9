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
.venv/bin/python -m pip install -q -e ".[navigation,power_grid,dev,ray,docs]"
# The documentation's browser test (tests/docs/test_browser.py) uses Debian's chromium; install it
# where we can, and never fail the set-up over it (the test then skips, saying why).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1 && { [ "$(id -u)" = 0 ] || sudo -n true 2>/dev/null; }; then
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo -n"
    { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
        chromium; } >.venv/chromium-install.log 2>&1 \
      || echo "setup: warning: could not install chromium (see .venv/chromium-install.log);" \
              "the docs browser test will be skipped" >&2
  else
    echo "setup: warning: no chromium and no apt-get as root; the docs browser test will be skipped" >&2
  fi
fi
