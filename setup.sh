#!/usr/bin/env bash
# Installs the Debian 12 packages mimic needs to build and test:
#   libopencv-dev clang libclang-dev  - the opencv crate's bindings (bindgen needs libclang; v4l's too)
#   opencv-data                       - OpenCV's face cascade: the skin detector masks faces with it
#   gcc-avr avr-libc                  - the Arduino firmware (firmware/)
#   simavr libsimavr-dev              - the simulated ATmega328P the firmware runs on in tests
#   g++ (with make, pkg-config)       - the fake camera the camera tests play (tools/fakecam)
#   fonts-dejavu-core                 - DejaVu Sans, the figures' font (read at run time, src/output/figures/mod.rs)
#   chromium chromium-driver          - the live view's browser tests (tests/view.rs, over WebDriver)
#   libavcodec-dev libavformat-dev    - FFmpeg's libraries (with libavutil-dev libswscale-dev): video files and JPEG
#   libavutil-dev libswscale-dev        (src/video; the ffmpeg-next crate's bindings, found with pkg-config)
# then builds the fake camera into target/release, then the learned hand models (tools/models/install.sh: PyPI wheels, checked and
# converted to ONNX, cached per user; MIMIC_SKIP_MODELS=1 skips that step).
# Safe to run again; uses sudo when not root.
set -euo pipefail
packages=(libopencv-dev opencv-data clang libclang-dev pkg-config make g++ gcc-avr avr-libc simavr libsimavr-dev fonts-dejavu-core chromium chromium-driver libavcodec-dev libavformat-dev libavutil-dev libswscale-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all Debian packages present"
else
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "setup: installing ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
# The fake V4L2 camera (an LD_PRELOAD library; the camera tests build it too).
root="$(cd "$(dirname "$0")" && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
case "$target" in /*) ;; *) target="$PWD/$target" ;; esac
make -s -C "$root/tools/fakecam" OUT="$target/release"
echo "setup: fake camera built ($target/release/libmimic_fakecam.so)"
# The learned hand models and libonnxruntime, per user (not via sudo); see tools/models/install.sh.
"$(dirname "$0")/tools/models/install.sh"
