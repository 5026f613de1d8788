#!/usr/bin/env bash
# Installs the Debian packages SAPIEN needs to render on the CPU (Mesa's lavapipe
# Vulkan driver, Mesa >= 23) when they are missing. Idempotent: on a ready machine
# it only runs two dpkg-query calls.
set -euo pipefail

mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/^([0-9]+).*/\1/'; }
have_pkg() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

major=$(mesa_version || true)
if have_pkg libvulkan1 && [ -n "${major}" ] && [ "${major}" -ge 23 ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null; then
  echo "setup: not a Debian machine; install a Vulkan loader and Mesa >= 23 (lavapipe) or a GPU driver yourself" >&2
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if command -v sudo >/dev/null; then SUDO="sudo"; else
    echo "setup: need root to install libvulkan1 and mesa-vulkan-drivers>=23 (run as root or install sudo)" >&2; exit 1
  fi
fi
codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
target=()
if [ "${codename}" = "bookworm" ]; then
  # Debian 12's stock Mesa 22.3 lacks descriptorBindingPartiallyBound: take Mesa from backports.
  src=/etc/apt/sources.list.d/bookworm-backports.sources
  if [ ! -f "${src}" ] && ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    uris=$(awk '/^URIs:/ && $2 !~ /security/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
    signed=$(awk '/^Signed-By:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
    uris=${uris:-http://deb.debian.org/debian}
    signed=${signed:-/usr/share/keyrings/debian-archive-keyring.gpg}
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' "${uris}" "${signed}" | ${SUDO} tee "${src}" >/dev/null
  fi
  target=(-t bookworm-backports)
fi
${SUDO} apt-get update -qq
DEBIAN_FRONTEND=noninteractive ${SUDO} apt-get install -y -qq "${target[@]}" libvulkan1 mesa-vulkan-drivers
