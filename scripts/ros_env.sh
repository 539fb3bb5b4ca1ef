# Source me (bash or zsh):  VENV=/path/to/venv source scripts/ros_env.sh
# Run environment for rclpy from the ros-jazzy-* PyPI wheels in $VENV (default <repo>/.venv)
# plus the agv_fleet_msgs built by scripts/build_msgs.sh into <repo>/install
# (override with MSGS_INSTALL_DIR). Safe to source more than once.
# ROS_DOMAIN_ID is left alone: pick a private one per test run.
# On a real ROS install, source /opt/ros/jazzy/setup.bash and install/setup.bash instead.

if [ -n "${BASH_SOURCE:-}" ]; then
  _agv_here="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
  _agv_here="${(%):-%x}"
else
  _agv_here="$0"
fi
_agv_repo="$(cd "$(dirname "$_agv_here")/.." && pwd)"
_agv_venv="${VENV:-$_agv_repo/.venv}"
_agv_install="${MSGS_INSTALL_DIR:-$_agv_repo/install}"

_agv_prepend() {  # _agv_prepend VAR DIR: put DIR first in VAR, once
  eval "_agv_cur=\"\${$1:-}\""
  _agv_new="$2"
  _agv_rest=$(printf '%s' "$_agv_cur" | tr ':' '\n' | grep -v -x -F -e "$2" -e '' | paste -sd: -)
  [ -n "$_agv_rest" ] && _agv_new="$_agv_new:$_agv_rest"
  export "$1=$_agv_new"
}

if [ ! -x "$_agv_venv/bin/python" ]; then
  echo "ros_env.sh: no venv at $_agv_venv (set VENV=...)" >&2
else
  _agv_venv="$(cd "$_agv_venv" && pwd)"
  [ -d "$_agv_install" ] && _agv_install="$(cd "$_agv_install" && pwd)"
  [ -f "$_agv_install/share/agv_fleet_msgs/package.xml" ] \
    || echo "ros_env.sh: agv_fleet_msgs not built in $_agv_install (run scripts/build_msgs.sh)" >&2
  _agv_pyver="$(_ROS_WHEELS_BOOTSTRAP_COMPLETE=1 "$_agv_venv/bin/python" -c \
    'import sys; print(f"python{sys.version_info[0]}.{sys.version_info[1]}")')"
  _agv_site="$_agv_venv/lib/$_agv_pyver/site-packages"
  [ -d "$_agv_site/rclpy" ] \
    || echo "ros_env.sh: no rclpy in $_agv_venv (pip install --require-hashes -r requirements/ros-jazzy.txt)" >&2

  # Libraries: ours first, then the wheels' bundled ones (what the .pth re-exec would add).
  for _agv_d in "$_agv_venv/lib" "$_agv_site"/ros_*.libs; do
    [ -d "$_agv_d" ] && _agv_prepend LD_LIBRARY_PATH "$_agv_d"
  done
  _agv_prepend LD_LIBRARY_PATH "$_agv_install/lib"
  # LD_LIBRARY_PATH is complete, so the wheels' .pth need not re-exec each python process.
  export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1

  _agv_prepend AMENT_PREFIX_PATH "$_agv_venv"
  _agv_prepend AMENT_PREFIX_PATH "$_agv_install"
  _agv_prepend PYTHONPATH "$_agv_install/lib/$_agv_pyver/site-packages"
  _agv_prepend PATH "$_agv_venv/bin"

  export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  # Loopback-only DDS configs, unless the caller chose others: Fast DDS then also announces
  # 127.0.0.1 (needed for a cyclonedds participant to reach ROS nodes), and Cyclone stays on lo.
  : "${FASTRTPS_DEFAULT_PROFILES_FILE:=$_agv_repo/scripts/fastdds_loopback.xml}"
  : "${CYCLONEDDS_URI:=file://$_agv_repo/scripts/cyclonedds_loopback.xml}"
  export FASTRTPS_DEFAULT_PROFILES_FILE CYCLONEDDS_URI
  export ROS_VERSION=2
  export ROS_PYTHON_VERSION=3
  export ROS_DISTRO=jazzy
fi
unset _agv_here _agv_repo _agv_venv _agv_install _agv_pyver _agv_site _agv_d \
      _agv_cur _agv_new _agv_rest
unset -f _agv_prepend
