#!/usr/bin/env bash
# Installs a CPU Vulkan driver (Mesa lavapipe >= 23) so SAPIEN's camera works without a GPU.
# Debian 12's own Mesa (22.3) is rejected by SAPIEN; bookworm-backports carries Mesa 25.
# Debian 13 ships Mesa 25 itself. Idempotent; needs root (or sudo).
set -euo pipefail
have_mesa() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 23 && dpkg-query -W libvulkan1 >/dev/null 2>&1
}
if have_mesa; then
  echo "vulkan: Mesa $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) lavapipe already installed"
  exit 0
fi
. "$(dirname "$0")/need-root.sh"
need_root "vulkan: need root to install mesa-vulkan-drivers >= 23 (lavapipe)"
debian=$(cut -d. -f1 /etc/debian_version 2>/dev/null || echo "")
export DEBIAN_FRONTEND=noninteractive
case "$debian" in
  12)
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
        | $SUDO tee /etc/apt/sources.list.d/clutterbench-backports.sources >/dev/null
    fi
    $SUDO apt-get update -q
    $SUDO apt-get install -y -q -t bookworm-backports mesa-vulkan-drivers libvulkan1 ;;
  13)
    $SUDO apt-get update -q
    $SUDO apt-get install -y -q mesa-vulkan-drivers libvulkan1 ;;
  *)
    echo "vulkan: unsupported system (/etc/debian_version: '$debian'); install Mesa >= 23 lavapipe by hand" >&2; exit 1 ;;
esac
have_mesa && echo "vulkan: installed Mesa $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) lavapipe"
