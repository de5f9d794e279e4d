#!/usr/bin/env bash
# Checks that the repository builds with `colcon build` as a ROS 2 workspace would, without a
# ROS install: colcon from PyPI in a scratch venv, the ament/rosidl CMake packages from the ROS 2
# wheels already in the project venv (patched by scripts/build_msgs.sh), the repository copied
# into WORK/ws/src/voxpose. Nothing is installed into the project venv.
#
# Usage: scripts/colcon_check.sh [WORK_DIR]   (default /tmp/voxpose-colcon; needs pip access
#        once, for colcon-common-extensions)
#
# Checks: both packages (voxpose_msgs from msgs_schema/, ament_cmake; voxpose, ament_python)
# build; the console scripts are in install/voxpose/lib/voxpose/ (where `ros2 run voxpose X`
# looks); the ament index, package.xml and config files are installed; the installed packages
# import from the install space; an installed entry point runs (a refused parameter: exit 2).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
work=${1:-/tmp/voxpose-colcon}
venv=$here/.venv
py=$venv/bin/python
[ -x "$py" ] || { echo "colcon_check: no project venv at $venv (run make setup)" >&2; exit 1; }
mkdir -p "$work"
if [ ! -x "$work/colcon-venv/bin/colcon" ]; then
  "$py" -m venv --system-site-packages "$work/colcon-venv"
  "$work/colcon-venv/bin/pip" install -q colcon-common-extensions
fi

ws=$work/ws
rm -rf "$ws"; mkdir -p "$ws/src/voxpose"
# the tracked files (what a clone has), plus the bundled model and mocap data
(cd "$here" && git ls-files -z | tar --null -T - -cf -) | tar -C "$ws/src/voxpose" -xf -

export AMENT_PREFIX_PATH=$venv PATH=$work/colcon-venv/bin:$PATH
cd "$ws"
# msgs_schema/ sits inside the voxpose package's directory, and colcon does not look inside a
# package it has identified: both paths are given (on a ROS system too).
colcon build --base-paths src/voxpose src/voxpose/msgs_schema \
  --cmake-args -DPython3_EXECUTABLE="$py" -DCMAKE_PREFIX_PATH="$venv" -DBUILD_TESTING=OFF \
  > "$work/colcon-build.log" 2>&1 || { tail -40 "$work/colcon-build.log" >&2; exit 1; }

fail() { echo "colcon_check: $*" >&2; exit 1; }
for s in voxpose voxpose-carver voxpose-estimator voxpose-player voxpose-recorder \
         voxpose-segmenter voxpose-markers voxpose-launch; do
  [ -x "install/voxpose/lib/voxpose/$s" ] || fail "missing entry point install/voxpose/lib/voxpose/$s"
done
[ -f install/voxpose/share/ament_index/resource_index/packages/voxpose ] || fail "no ament index marker"
[ -f install/voxpose/share/voxpose/package.xml ] || fail "no share/voxpose/package.xml"
[ -f install/voxpose/share/voxpose/config/fastdds.xml ] || fail "no share/voxpose/config"
[ -f install/voxpose_msgs/share/voxpose_msgs/msg/VoxelGrid.msg ] || fail "no VoxelGrid.msg installed"

sp=$(ls -d "$ws"/install/voxpose/lib/python3*/site-packages):$(ls -d "$ws"/install/voxpose_msgs/lib/python3*/site-packages)
export AMENT_PREFIX_PATH=$ws/install/voxpose_msgs:$ws/install/voxpose:$venv PYTHONPATH=$sp
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((RANDOM % 100 + 101))}
"$py" - "$ws" <<'EOF' || fail "the install space does not import"
import sys
import voxpose_core.pipeline as p, voxpose_msgs.msg as m, voxpose_ros.carver as c
ws = sys.argv[1]
for mod in (p, m, c):
    assert mod.__file__.startswith(ws + "/install/"), mod.__file__
assert p.DEFAULT_MODEL.is_file(), p.DEFAULT_MODEL
m.VoxelGrid()
EOF
set +e
out=$("$py" install/voxpose/lib/voxpose/voxpose-carver --ros-args -p timeout_ms:=-1 2>&1)
code=$?
set -e
[ "$code" = 2 ] && grep -q "timeout_ms" <<<"$out" \
  || fail "install/voxpose/lib/voxpose/voxpose-carver did not refuse a bad parameter (exit $code): $out"
echo "colcon_check: voxpose_msgs and voxpose built with colcon in $ws; entry points in install/voxpose/lib/voxpose/"
