#!/usr/bin/env bash
# Installs Debian's headless-capable Chromium for the slow tier's viewer test (a real browser opening
# `clutterbench view --web`). Idempotent; needs root (or sudo).
set -euo pipefail
if command -v chromium >/dev/null; then
  echo "chromium: $(chromium --version 2>/dev/null | head -1) already installed"
  exit 0
fi
SUDO=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null; then SUDO=sudo; else
    echo "chromium: need root to install Debian's chromium; run this script as root" >&2; exit 1
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get install -y -q chromium || { $SUDO apt-get update -q && $SUDO apt-get install -y -q chromium; }
