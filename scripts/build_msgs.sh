#!/usr/bin/env bash
# Build msgs_spec/ (ROS 2 package coverage_interfaces) and install it into a venv prefix.
# Usage: bash scripts/build_msgs.sh VENV_DIR
# Idempotent: re-running reconfigures/rebuilds incrementally and re-installs.
set -euo pipefail

if [ $# -ne 1 ]; then
  echo "usage: $0 VENV_DIR" >&2
  exit 2
fi

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$(cd "$1" && pwd)"
PY="$VENV/bin/python"
SRC="$REPO/msgs_spec"
BUILD="$REPO/build/msgs_spec"
LOG="$BUILD/build.log"

[ -x "$PY" ] || { echo "build_msgs: no python at $PY" >&2; exit 1; }

# 1. Tools. The ROS wheels bring everything except cmake/ninja (and a C/C++ compiler).
pkgs=()
command -v cmake >/dev/null 2>&1 || pkgs+=(cmake)
command -v ninja >/dev/null 2>&1 || pkgs+=(ninja-build)
{ command -v c++ >/dev/null 2>&1 && command -v cc >/dev/null 2>&1; } || pkgs+=(g++)
if [ ${#pkgs[@]} -gt 0 ]; then
  echo "build_msgs: installing ${pkgs[*]} with apt-get"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${pkgs[@]}" >/dev/null
fi

# 2. Paths of this interpreter (the venv's include is the base interpreter's).
read -r PY_INC NP_INC PURELIB < <("$PY" - <<'EOF'
import os, sys, sysconfig, numpy
inc = sysconfig.get_paths()['include']
if not os.path.exists(os.path.join(inc, 'Python.h')):
    inc = sysconfig.get_config_var('INCLUDEPY') or inc
print(inc, numpy.get_include(), sysconfig.get_paths()['purelib'])
EOF
)
if [ ! -f "$PY_INC/Python.h" ]; then
  echo "build_msgs: Python.h not found in $PY_INC (install the python3.11 dev headers)" >&2
  exit 1
fi
# Relative to the prefix, so the module lands on the venv's sys.path.
PY_INSTALL_DIR="$("$PY" -c "import os,sys; print(os.path.relpath(sys.argv[1], sys.argv[2]))" "$PURELIB" "$VENV")"

# 3. The wheels' exported cmake targets hard-code the manylinux build interpreter; point them here.
OLD_PY_INC=/opt/python/cp311-cp311/include/python3.11
OLD_NP_INC=/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include
mapfile -t stale < <(grep -rlF --include='*.cmake' -e "$OLD_PY_INC" -e "$OLD_NP_INC" \
  "$VENV/share" "$VENV/lib/cmake" 2>/dev/null || true)
if [ ${#stale[@]} -gt 0 ]; then
  sed -i -e "s|$OLD_NP_INC|$NP_INC|g" -e "s|$OLD_PY_INC|$PY_INC|g" "${stale[@]}"
  echo "build_msgs: rewrote interpreter paths in ${#stale[@]} exported cmake files"
fi

# 4. Configure, build, install (output to a log; shown only on failure).
# A build dir configured for another venv caches that venv's package paths: start over.
if [ -f "$BUILD/CMakeCache.txt" ] &&
   ! grep -qxF "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$BUILD/CMakeCache.txt"; then
  rm -rf "$BUILD"
fi
mkdir -p "$BUILD"
export AMENT_PREFIX_PATH="$VENV"
start=$(date +%s)
if ! {
  cmake -S "$SRC" -B "$BUILD" -G Ninja \
    -DCMAKE_PREFIX_PATH="$VENV" \
    -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$PY" \
    -DPYTHON_INSTALL_DIR="$PY_INSTALL_DIR" \
    -DBUILD_TESTING=OFF \
    -DCMAKE_BUILD_TYPE=Release &&
  cmake --build "$BUILD" &&
  cmake --install "$BUILD"
} >"$LOG" 2>&1; then
  tail -n 60 "$LOG" >&2
  echo "build_msgs: build failed, full log: $LOG" >&2
  exit 1
fi

# 5. Make sure the installed module is on the venv's sys.path (fallback: a .pth).
if [ ! -d "$PURELIB/coverage_interfaces" ]; then
  found="$(find "$VENV" -type d -name coverage_interfaces -path '*-packages/*' | head -n 1)"
  [ -n "$found" ] || { echo "build_msgs: installed python module not found" >&2; exit 1; }
  dirname "$found" >"$PURELIB/coverage_interfaces.pth"
fi

# 6. Verify with a clean environment: import and load the C type support.
env -u PYTHONPATH -u LD_LIBRARY_PATH -u _ROS_WHEELS_BOOTSTRAP_COMPLETE -u AMENT_PREFIX_PATH \
  "$PY" -c "
from coverage_interfaces.msg import GnnPacket, FieldObservation, DualWeights, CoverageCosts
for m in (GnnPacket, FieldObservation, DualWeights, CoverageCosts):
    type(m).__import_type_support__()
    m()
" || { echo "build_msgs: coverage_interfaces does not import with $PY" >&2; exit 1; }

echo "build_msgs: coverage_interfaces installed into $VENV ($(( $(date +%s) - start )) s)"
