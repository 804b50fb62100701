# Sourced by the install scripts: sets SUDO to "" (root) or "sudo", or exits naming what needs root.
#   need_root WHAT   e.g. need_root "vulkan: need root to install mesa-vulkan-drivers >= 23 (lavapipe)"
need_root() {
  SUDO=""
  if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null; then SUDO=sudo; else
      echo "$1; run this script as root" >&2; exit 1
    fi
  fi
}
