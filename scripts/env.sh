# Source this file to get the nfodd environment in the current shell:
#   source scripts/env.sh            (ROS 2 underlay + venv + this workspace's install/)
# It works for both install paths that scripts/setup.sh supports.
case $- in *u*) _nfodd_u=1;; *) _nfodd_u=0;; esac
set +u
_nfodd_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
_nfodd_venv=${NFODD_VENV:-$_nfodd_root/.venv}
_nfodd_ros=${NFODD_ROS_SETUP:-/opt/ros/jazzy/setup.bash}
if [[ -f "$_nfodd_ros" ]]; then
  source "$_nfodd_ros"
  export NFODD_ROS_MODE=system
else
  # PyPI wheels: the venv root is the ament prefix of the ROS packages.
  export AMENT_PREFIX_PATH="$_nfodd_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  export CMAKE_PREFIX_PATH="$_nfodd_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
  export NFODD_ROS_MODE=pypi
fi
if [[ -f "$_nfodd_venv/bin/activate" ]]; then
  VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_nfodd_venv/bin/activate"
fi
if [[ "${1:-}" != "--no-workspace" && -f "$_nfodd_root/install/local_setup.bash" ]]; then
  source "$_nfodd_root/install/local_setup.bash"
fi
[[ $_nfodd_u == 1 ]] && set -u
unset _nfodd_root _nfodd_venv _nfodd_ros _nfodd_u
