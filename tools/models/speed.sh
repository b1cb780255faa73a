#!/usr/bin/env bash
# Developer tool: mimic's landmark replay against MediaPipe Hands' own Python
# solution on the same clip, side by side, interleaved (timings on a shared
# machine drift; alternating the two keeps the ratio fair).
#
#   tools/models/speed.sh CLIP.mp4 [ROUNDS] [-- extra mimic replay args]
#
# Needs the developer venv of tools/models/README.md: PYTHON (default
# python3) must import mediapipe. mimic is target/release/mimic (build it
# first). Prints each round and the medians, both for the full model in
# video/tracking mode:
#   - throughput, stream against loop: mimic's frames from the first read to
#     the last detection (its summary's `frames` time) against MediaPipe's
#     decode + inference loop (its import and model loading not counted);
#   - mimic's whole replay wall time (process start, model loading,
#     decoding, detection, plan and outputs) against MediaPipe's loop;
#   - the same against MediaPipe's whole process (Python, imports, model).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
clip="${1:?usage: speed.sh CLIP.mp4 [ROUNDS] [-- mimic replay args]}"
shift
rounds=5
if [[ $# -gt 0 && $1 != -- ]]; then rounds="$1"; shift; fi
[[ ${1:-} == -- ]] && shift
py="${PYTHON:-python3}"
mimic="$root/target/release/mimic"
[[ -x $mimic ]] || { echo "speed.sh: build first: cargo build --release" >&2; exit 1; }
"$py" -c 'import mediapipe' 2>/dev/null ||
  { echo "speed.sh: $py cannot import mediapipe (see tools/models/README.md, the developer venv)" >&2; exit 1; }
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
ours=() stream=() theirs=() whole=()
for ((i = 1; i <= rounds; i++)); do
  s=$(date +%s.%N)
  "$mimic" replay "$clip" --detector landmarks --out "$out/run" --force "$@" >"$out/summary" 2>"$out/err" ||
    { cat "$out/err" >&2; exit 1; }
  e=$(date +%s.%N)
  ours+=("$(awk -v a="$s" -v b="$e" 'BEGIN {print b - a}')")
  st=$(sed -n 's/^wall time .* frames \([0-9.]*\) s (.*/\1/p' "$out/summary")
  [[ -n $st ]] || { echo "speed.sh: mimic's summary has no frames time" >&2; cat "$out/summary" >&2; exit 1; }
  stream+=("$st")
  s=$(date +%s.%N)
  mp=$("$py" "$here/mediapipe_reference.py" "$clip" 2>/dev/null | sed -n 's/^ *wall \([0-9.]*\) s.*/\1/p')
  e=$(date +%s.%N)
  [[ -n $mp ]] || { echo "speed.sh: mediapipe_reference.py printed no wall time" >&2; exit 1; }
  theirs+=("$mp")
  whole+=("$(awk -v a="$s" -v b="$e" 'BEGIN {print b - a}')")
  printf 'round %d: mimic %.2f s (its frames %.2f s), MediaPipe %.2f s (its whole process %.2f s)\n' \
    "$i" "${ours[-1]}" "${stream[-1]}" "$mp" "${whole[-1]}"
done
median() { printf '%s\n' "$@" | sort -g | awk '{a[NR]=$1} END {print (NR%2) ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2}'; }
m=$(median "${ours[@]}")
f=$(median "${stream[@]}")
p=$(median "${theirs[@]}")
w=$(median "${whole[@]}")
frames=$(sed -n 's/.*"frames": \([0-9]*\).*/\1/p' "$out/run/summary.json" | head -1)
awk -v r="$rounds" -v n="$frames" -v m="$m" -v f="$f" -v p="$p" -v w="$w" 'BEGIN {
  printf "median over %d rounds, %d frames\n", r, n
  printf "throughput, stream against loop: mimic %.2f s (%.0f fps), MediaPipe %.2f s (%.0f fps): mimic x%.2f\n", f, n / f, p, n / p, p / f
  printf "the whole replay against MediaPipe loop: %.2f s (%.0f fps) against %.2f s: mimic x%.2f\n", m, n / m, p, p / m
  printf "whole process against whole process (MediaPipe with its import and model loading): %.2f s against %.2f s: mimic x%.2f\n", m, w, w / m
}'
