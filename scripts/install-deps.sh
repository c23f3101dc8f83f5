#!/usr/bin/env bash
# Installs the system packages tello-yaw builds against (FFmpeg dev libraries, libclang for
# bindgen, pkg-config). Idempotent: installs only what is missing. Debian/Ubuntu; run as root or
# with sudo available. macOS: `brew install ffmpeg pkg-config llvm` instead (see README).
set -euo pipefail

pkgs=(libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libswresample-dev
      libavdevice-dev libavfilter-dev pkg-config libclang-dev)

if ! command -v apt-get >/dev/null 2>&1; then
  echo "install-deps: no apt-get here; install FFmpeg (>= 5.1) dev libraries, pkg-config and libclang yourself" >&2
  exit 1
fi

missing=()
for p in "${pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

if [ ${#missing[@]} -gt 0 ]; then
  echo "install-deps: installing ${missing[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "install-deps: system packages already present"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "install-deps: cargo not found; install Rust with rustup (https://rustup.rs) and re-run" >&2
  exit 1
fi
