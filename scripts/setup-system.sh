#!/usr/bin/env bash
# System packages the Python stack needs on Debian (open3d's libraries, python3-venv).
# Installs only what is missing, and says so.
set -euo pipefail
missing=()
# open3d's wheel links libusb-1.0 (and libgomp); kiss-icp/open3d need them at import time.
# `readelf -d open3d/libOpen3D.so` (open3d 0.20) also needs libEGL, libGL, libX11, libudev, libidn2.
for pkg in libusb-1.0-0 libgomp1 libegl1 libgl1 libx11-6 libudev1 libidn2-0; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
# $1: the interpreter the Makefile makes .venv with; Debian's python3 has its venv module in a package of its own
if [ "${1:-}" = /usr/bin/python3 ] && ! /usr/bin/python3 -c 'import ensurepip, venv' 2>/dev/null; then
  missing+=(python3-venv)
fi
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
echo "setup-system: installing Debian packages needed by open3d and .venv: ${missing[*]}"
if [ "$(id -u)" -ne 0 ]; then
  SUDO=sudo
else
  SUDO=
fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
