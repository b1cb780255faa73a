#!/usr/bin/env bash
# Installs the Debian 12 packages mimic needs to build and test:
#   libopencv-dev clang libclang-dev  - the opencv crate's bindings (bindgen needs libclang; v4l's too)
#   gcc-avr avr-libc                  - the Arduino firmware (firmware/)
#   simavr libsimavr-dev              - the simulated ATmega328P the firmware runs on in tests
# Safe to run again; uses sudo when not root.
set -euo pipefail
packages=(libopencv-dev clang libclang-dev pkg-config make gcc-avr avr-libc simavr libsimavr-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all Debian packages present"
  exit 0
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "setup: installing ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
