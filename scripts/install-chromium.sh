#!/usr/bin/env bash
# Installs Debian's headless-capable Chromium for the slow tier's viewer test (a real browser opening
# `clutterbench view --web`). Idempotent; needs root (or sudo).
set -euo pipefail
if command -v chromium >/dev/null; then
  echo "chromium: $(chromium --version 2>/dev/null | head -1) already installed"
  exit 0
fi
. "$(dirname "$0")/need-root.sh"
need_root "chromium: need root to install Debian's chromium"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get install -y -q chromium || { $SUDO apt-get update -q && $SUDO apt-get install -y -q chromium; }
