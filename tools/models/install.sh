#!/usr/bin/env bash
# Set-up step (called by setup.sh): installs mimic's learned hand models, the
# onnxruntime library and OpenVINO's CPU plugin into
#     ${MIMIC_MODELS_DIR:-${XDG_DATA_HOME:-$HOME/.local/share}/mimic/models}
# mimic never downloads anything at run time; this is the only place it happens.
#
# Where things come from: two PyPI wheels fetched by exact name and version,
# mediapipe 0.10.14 (the four TFLite hand networks, Apache-2.0) and
# onnxruntime-openvino 1.24.1 (libonnxruntime.so with its OpenVINO execution
# provider, MIT, and the OpenVINO 2025.4.1 runtime it loads, Apache-2.0; only
# the CPU plugin is installed). Every wheel, every file taken out of one and
# every converted model is checked against a sha256 pinned below; the networks
# are converted to ONNX by tflite2onnx.py (beside this script) in a private venv
# in ${XDG_CACHE_HOME:-$HOME/.cache}/mimic, never the system Python.
#
# Crash safety: a rebuild first deletes the manifest, builds every file in a
# staging folder beside the target, renames the files into place and renames
# manifest.toml in last. A manifest therefore only ever describes a complete set;
# a killed run leaves none, and the next run starts over.
#
# Second run: if manifest.toml lists exactly the pinned files and each still has
# its size and sha256, it prints one line and exits, without pip or the network.
# MIMIC_SKIP_MODELS=1 skips the step altogether.
set -euo pipefail

say() { echo "models: $*"; }
die() { echo "models: error: $*" >&2; exit 1; }

if [ "${MIMIC_SKIP_MODELS:-}" = 1 ]; then
  say "skipped (MIMIC_SKIP_MODELS=1)"
  exit 0
fi

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
cache=${XDG_CACHE_HOME:-${HOME:?HOME is not set}/.cache}/mimic
dest=${MIMIC_MODELS_DIR:-${XDG_DATA_HOME:-$HOME/.local/share}/mimic/models}
manifest=$dest/manifest.toml

# ---------------------------------------------------------------- pins ------

MP_SPEC=mediapipe==0.10.14
MP_PLATFORM=manylinux_2_17_x86_64
MP_WHEEL=mediapipe-0.10.14-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl
MP_WHEEL_SHA=a807328339e7356fda0bb14df12fedbf1d33bdf81649c5f8666b0026b1cc30b4
ORT_SPEC=onnxruntime-openvino==1.24.1
ORT_PLATFORM=manylinux_2_28_x86_64
ORT_WHEEL=onnxruntime_openvino-1.24.1-cp311-cp311-manylinux_2_28_x86_64.whl
ORT_WHEEL_SHA=3007c803634cc69c6d52af1dea7ce729d9bb62b9a11070fd2f959119199007a8

# The converter's own packages, all pinned by hash (Python 3.11, x86_64; both of
# protobuf's wheels are listed because pip picks either, depending on the platform tags).
REQUIREMENTS='tflite==2.18.0 --hash=sha256:a49a4316530377c597bb272176c12d5d3c4453640118b068c93a8c3cc6c5c2c1
flatbuffers==26.12.11 --hash=sha256:d66fbef33012bcb895eed8254f91ced8c3d5ef4ed6019ae3fe96195edd53e6b3
onnx==1.23.2 --hash=sha256:c03ecf6b835d136108eeaeeafbd0026fc7b3cf98661409fbc6b63d5a29361348
numpy==2.4.6 --hash=sha256:89cd468399cfd2504718f0ba50e410dca55a170b61a02ad92bb18c8a65186e93
protobuf==7.37.0 --hash=sha256:b711b8fea9ed92527a2239b1fc22b6f70a05ef1d58ff602d4698e35f10b271c7 --hash=sha256:34913c332e903b77d163aa93648243d050ad93687dae8fdd4ea88a0a88911e6f
ml_dtypes==0.7.0 --hash=sha256:d214c910cabaf80aa1ee37b0f25131e20d7a6474182e5293a68985b0421299da
typing_extensions==4.16.0 --hash=sha256:481caa481374e813c1b176ada14e97f1f67a4539ce9cfeb3f350d78d6370c2e8
'

# Files taken out of the wheels: "wheel-var  path-in-wheel  sha256".
declare -A MEMBER=(
  [palm_detection_full.tflite]="MP mediapipe/modules/palm_detection/palm_detection_full.tflite 1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54"
  [palm_detection_lite.tflite]="MP mediapipe/modules/palm_detection/palm_detection_lite.tflite e9a4aaddf90dda56a87235303cf00e4c2d3fb28725f68fd88772997dac905c18"
  [hand_landmark_full.tflite]="MP mediapipe/modules/hand_landmark/hand_landmark_full.tflite 11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3"
  [hand_landmark_lite.tflite]="MP mediapipe/modules/hand_landmark/hand_landmark_lite.tflite 048edd3645c9bf7397d19a9f6e3a42957d6e414c9bea6598030a2e9b624156e6"
  [libonnxruntime.so.1.24.1]="ORT onnxruntime/capi/libonnxruntime.so.1.24.1 2d963a419b96018b79dfe63bb50120ddcb724149912a8a6d8ac747a557c089f4"
  [libonnxruntime_providers_shared.so]="ORT onnxruntime/capi/libonnxruntime_providers_shared.so 5e02c1ff90e7d71365264dbb6767c00f04a8b57a96cddbc0085c61fa1393250d"
  [libonnxruntime_providers_openvino.so]="ORT onnxruntime/capi/libonnxruntime_providers_openvino.so bf0159d2681d76e7de03fbd302a9204e5490f30816bd41826d57acf7a8dff363"
  [libopenvino.so.2541]="ORT onnxruntime/capi/libopenvino.so.2541 ac9634b715a242a61644c77bc38f17508fe73f517e418027e2410f4bee004943"
  [libopenvino_onnx_frontend.so.2541]="ORT onnxruntime/capi/libopenvino_onnx_frontend.so.2541 f426710881d8c1a01d5ed6d7eaa076d923b19983d3ab3a18bb19d25dba7d8923"
  [libopenvino_intel_cpu_plugin.so]="ORT onnxruntime/capi/libopenvino_intel_cpu_plugin.so 034df890550ae9199fe5f8608c0df8fd0fe355f303bad56bea10bae14c14c3cb"
  [libtbb.so.12]="ORT onnxruntime/capi/libtbb.so.12 6781dc6aa8b2ca237d0164258e70266a44667756c02a9a039782ec1d1a67b653"
  [LICENSE-mediapipe.txt]="MP mediapipe-0.10.14.dist-info/LICENSE 8707eef0533987efc5b155d64761eeb6e20793f50b9bd1a68dad1cf4719d0ed8"
  # onnxruntime's dist-info has no licence file; the wheel carries it in the package.
  [LICENSE-onnxruntime.txt]="ORT onnxruntime/LICENSE 2f07c72751aed99790b8a4869cf2311df85a860b22ded05fa22803587a48922c"
  [ThirdPartyNotices-onnxruntime.txt]="ORT onnxruntime/ThirdPartyNotices.txt 0e07b95f3a8d6230037707c5c4a2b554d12c4cb67369669ac255635528ffcee2"
)

# Converted models: "source.tflite  output names (TFLite order)  sha256 of the ONNX".
# The converter is deterministic, so a different sha256 means a different model.
declare -A ONNX=(
  [palm_detection_full.onnx]="palm_detection_full.tflite regressors,classificators ff0f9075bf1139001eb07aacd8e8930b3b343e0d47a1a8d4be6d2c48a52c6f5b"
  [palm_detection_lite.onnx]="palm_detection_lite.tflite regressors,classificators 7589eb31b14d7fd1454002ce5a93964a9bc4fd7c3209df1cbc53fbc40e211b46"
  [hand_landmark_full.onnx]="hand_landmark_full.tflite landmarks,presence,handedness,world_landmarks 156febc3b4397edf2d323369e285871ad22e87a93e6c908d69c687441ee04803"
  [hand_landmark_lite.onnx]="hand_landmark_lite.tflite landmarks,presence,handedness,world_landmarks 5bac7d78af46dd0f4f2ffdd821c95a797dbc0d76ea7168dcf13d5c843dc95857"
)

# What ends up in $dest besides the manifest, in manifest order.
INSTALLED=(palm_detection_full.onnx palm_detection_lite.onnx hand_landmark_full.onnx
  hand_landmark_lite.onnx libonnxruntime.so.1.24.1 libonnxruntime_providers_shared.so
  libonnxruntime_providers_openvino.so libopenvino.so.2541 libopenvino_onnx_frontend.so.2541
  libopenvino_intel_cpu_plugin.so libtbb.so.12 LICENSE-mediapipe.txt
  LICENSE-onnxruntime.txt ThirdPartyNotices-onnxruntime.txt)

pinned_sha() {  # the sha256 a file in $dest must have
  local _a _b hash
  read -r _a _b hash <<<"${ONNX[$1]:-${MEMBER[$1]}}"
  echo "$hash"
}

last_log_line() { grep -v '^[[:space:]]*$' "$log" | tail -n 1 | cut -c1-200; }

sha() { sha256sum "$1" | cut -d' ' -f1; }

check_sha() {  # file expected label
  local got
  got=$(sha "$1")
  [ "$got" = "$2" ] || die "checksum mismatch for $3: expected $2, got $got"
}

# -------------------------------------------------------------- fast path ---

# Lines "name bytes sha256" for each [[file]] of the manifest (we write the three keys in that order).
manifest_entries() {
  awk -F' = ' '
    /^name = /   { n = $2; gsub(/"/, "", n) }
    /^bytes = /  { b = $2 }
    /^sha256 = / { s = $2; gsub(/"/, "", s); print n, b, s }' "$manifest"
}

up_to_date() {
  [ -f "$manifest" ] || return 1
  local entries want name bytes _hash
  entries=$(manifest_entries) || return 1
  # The manifest must describe exactly what this version of the script installs ...
  want=$(for name in "${INSTALLED[@]}"; do echo "$name $(pinned_sha "$name")"; done | sort)
  [ "$(awk '{ print $1, $3 }' <<<"$entries" | sort)" = "$want" ] || return 1
  # ... and every file must still be what the manifest says.
  while read -r name bytes _hash; do
    [ -f "$dest/$name" ] && [ "$(stat -c %s "$dest/$name")" = "$bytes" ] || return 1
  done <<<"$entries"
  (cd "$dest" && awk '{ print $3 "  " $1 }' <<<"$entries" | sha256sum --check --status --strict)
}

if up_to_date; then
  say "up to date in $dest"
  exit 0
fi

# -------------------------------------------------------------- slow path ---

started=$SECONDS
[ "$(uname -m)" = x86_64 ] || die "the pinned onnxruntime library is for x86_64 Linux; this is $(uname -m)"
command -v python3 >/dev/null || die "python3 not found (Debian: apt-get install python3)"
pyver=$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')
[ "$pyver" = 3.11 ] || die "the converter's pinned wheels are for CPython 3.11 (Debian 12's python3); python3 is $pyver"

mkdir -p "$cache/wheels" "$dest"

# One installer at a time per user; another run may have finished while we waited.
exec 9>"$cache/install.lock"
flock 9
if up_to_date; then
  say "up to date in $dest"
  exit 0
fi
# From here on the set is being rebuilt: a stale manifest must not vouch for it.
# It is kept aside (until the new set is in place, even across a run that dies)
# to remove what an older install listed and this one does not (an older
# onnxruntime, say).
previous=$dest/.manifest.previous
[ ! -f "$manifest" ] || mv -f "$manifest" "$previous"
log=$cache/install.log
: >"$log"

temps=()
cleanup() { [ ${#temps[@]} -eq 0 ] || rm -rf "${temps[@]}"; }
trap cleanup EXIT

# --- the converter's Python environment (cached; rebuilt when REQUIREMENTS change)

req_key=$(printf '%s' "$REQUIREMENTS" | sha256sum | cut -c1-12)
pyenv=$cache/converter-$req_key
if [ ! -f "$pyenv/.complete" ]; then
  rm -rf "$pyenv"
  printf '%s' "$REQUIREMENTS" >"$cache/converter-requirements.txt"
  pip_flags=(--disable-pip-version-check --no-input --quiet --require-hashes --only-binary=:all: --no-deps
    -r "$cache/converter-requirements.txt")
  if python3 -m venv "$pyenv" >>"$log" 2>&1; then
    say "installing the converter's packages into $pyenv"
    "$pyenv/bin/python" -m pip install "${pip_flags[@]}" >>"$log" 2>&1 ||
      die "pip install of the converter's packages failed: $(last_log_line) (details: $log)"
    echo venv >"$pyenv/.complete"
  else
    # Debian ships venv's pip bootstrap separately (python3-venv). Without it, a
    # private --target folder used through PYTHONPATH is just as isolated.
    rm -rf "$pyenv"
    say "python3 -m venv is unavailable (Debian: python3-venv); installing the converter's packages with pip --target into $pyenv"
    python3 -m pip --version >/dev/null 2>&1 ||
      die "neither python3 -m venv nor python3 -m pip works (Debian: apt-get install python3-venv or python3-pip)"
    python3 -m pip install --target "$pyenv/site" "${pip_flags[@]}" >>"$log" 2>&1 ||
      die "pip install --target of the converter's packages failed: $(last_log_line) (details: $log)"
    echo target >"$pyenv/.complete"
  fi
fi
if [ "$(cat "$pyenv/.complete")" = venv ]; then
  py=("$pyenv/bin/python")
  pip=("$pyenv/bin/python" -m pip)
else
  py=(env "PYTHONPATH=$pyenv/site" python3 -s)
  pip=(python3 -m pip)
fi

# --- the two wheels (cached by name; a cached wheel is re-verified every time)

fetch_wheel() {  # spec platform wheel-file sha256
  local spec=$1 platform=$2 file=$3 want=$4 tmp
  if [ -f "$cache/wheels/$file" ] && [ "$(sha "$cache/wheels/$file")" = "$want" ]; then
    return
  fi
  rm -f "$cache/wheels/$file"
  say "downloading $spec"
  tmp=$(mktemp -d "$cache/wheels/.download.XXXXXX")
  temps+=("$tmp")
  "${pip[@]}" download --disable-pip-version-check --no-input --quiet --no-deps --only-binary=:all: \
    --platform "$platform" --python-version 3.11 -d "$tmp" "$spec" >>"$log" 2>&1 ||
    die "pip download $spec failed: $(last_log_line) (details: $log)"
  [ -f "$tmp/$file" ] || die "pip download $spec did not produce $file (got: $(ls "$tmp"))"
  check_sha "$tmp/$file" "$want" "$file"
  mv "$tmp/$file" "$cache/wheels/$file"
}
fetch_wheel "$MP_SPEC" "$MP_PLATFORM" "$MP_WHEEL" "$MP_WHEEL_SHA"
fetch_wheel "$ORT_SPEC" "$ORT_PLATFORM" "$ORT_WHEEL" "$ORT_WHEEL_SHA"

# --- staging, beside $dest so that moving into place is a rename

parent=$(dirname "$dest")
stage_prefix=".$(basename "$dest").staging."
rm -rf "${parent:?}/$stage_prefix"*  # left by killed runs; we hold the lock
stage=$(mktemp -d "$parent/${stage_prefix}XXXXXX")
temps+=("$stage")
mkdir "$stage/src"

wheel_of() { if [ "$1" = MP ]; then echo "$MP_WHEEL"; else echo "$ORT_WHEEL"; fi; }
wheel_sha_of() { if [ "$1" = MP ]; then echo "$MP_WHEEL_SHA"; else echo "$ORT_WHEEL_SHA"; fi; }

extract() {  # wheel path-in-wheel output (the system python3's zipfile: unzip may be absent)
  python3 -I -c '
import shutil, sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z, z.open(sys.argv[2]) as src, open(sys.argv[3], "wb") as dst:
    shutil.copyfileobj(src, dst, 1 << 20)' "$1" "$2" "$3" 2>>"$log" ||
    die "cannot extract $2 from $(basename "$1") (details: $log)"
}

for name in "${!MEMBER[@]}"; do
  read -r which path want <<<"${MEMBER[$name]}"
  case $name in
    *.tflite) out=$stage/src/$name ;;  # conversion input only, not installed
    *) out=$stage/$name ;;
  esac
  extract "$cache/wheels/$(wheel_of "$which")" "$path" "$out"
  check_sha "$out" "$want" "$path in $(wheel_of "$which")"
done

converter_version=$("${py[@]}" "$here/tflite2onnx.py" --version 2>>"$log") ||
  die "the converter does not run (details: $log)"
for name in "${INSTALLED[@]}"; do
  [ -n "${ONNX[$name]:-}" ] || continue
  read -r src outputs want <<<"${ONNX[$name]}"
  say "converting $src"
  "${py[@]}" "$here/tflite2onnx.py" "$stage/src/$src" "$stage/$name" --outputs "$outputs" >>"$log" 2>&1 ||
    die "conversion of $src failed: $(last_log_line) (details: $log)"
  check_sha "$stage/$name" "$want" "converted $name (converter $converter_version)"
done

# --- manifest (TOML), then everything into place

toml_entry() {  # name
  local name=$1 src _rest which path source_sha
  printf '\n[[file]]\nname = "%s"\nbytes = %s\nsha256 = "%s"\n' \
    "$name" "$(stat -c %s "$stage/$name")" "$(sha "$stage/$name")"
  if [ -n "${ONNX[$name]:-}" ]; then
    read -r src _rest <<<"${ONNX[$name]}"
    read -r which path source_sha <<<"${MEMBER[$src]}"
    printf 'origin = "converted"\nwheel = "%s"\nwheel_sha256 = "%s"\npath_in_wheel = "%s"\nsource_sha256 = "%s"\nconverter = "tools/models/tflite2onnx.py %s"\n' \
      "$(wheel_of "$which")" "$(wheel_sha_of "$which")" "$path" "$source_sha" "$converter_version"
  else
    read -r which path _rest <<<"${MEMBER[$name]}"
    printf 'origin = "extracted"\nwheel = "%s"\nwheel_sha256 = "%s"\npath_in_wheel = "%s"\n' \
      "$(wheel_of "$which")" "$(wheel_sha_of "$which")" "$path"
  fi
}
{
  echo "# mimic's learned hand models, written by tools/models/install.sh; do not edit."
  echo "# The installer trusts this file only while every entry matches the file beside it."
  echo "format = 1"
  for name in "${INSTALLED[@]}"; do toml_entry "$name"; done
} >"$stage/manifest.toml"

# Durable before visible: a power cut after the renames must not leave empty files.
sync "$stage"/* 2>/dev/null || sync
rm -f "$manifest"
for name in "${INSTALLED[@]}"; do
  mv -f "$stage/$name" "$dest/$name"
done
mv -f "$stage/manifest.toml" "$manifest"
if [ -f "$previous" ]; then
  while read -r name _rest; do
    case " ${INSTALLED[*]} " in *" $name "*) continue ;; esac
    # Only plain names of files: never a path, a dot file or the manifest.
    case $name in */* | .* | manifest.toml | '') continue ;; esac
    if [ -f "$dest/$name" ] || [ -L "$dest/$name" ]; then rm -f "${dest:?}/$name"; fi
  done < <(manifest="$previous" manifest_entries || true)
  rm -f "$previous"
fi

say "installed ${#INSTALLED[@]} files in $dest ($((SECONDS - started)) s)"
