# shellcheck shell=bash
# Source me (bash): `source env.sh` from any directory gives a shell with the fivebar workspace
# ready: ROS 2 Jazzy from /opt/ros/jazzy (or FIVEBAR_ROS_SETUP) when installed, else the ROS
# wheels of .venv (with the ros2 CLI and launch that scripts/setup.sh builds into
# .venv/ros2-tools); then the built workspace (install/setup.bash) if it exists. Also sets the
# network rule: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID (default 7, keeps an
# existing value). Installs nothing: run `make build` (or scripts/setup.sh) first.
# Set FIVEBAR_ENV_NO_OVERLAY=1 to skip install/setup.bash (the build scripts do).

_fivebar_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
_fivebar_ros_setup="${FIVEBAR_ROS_SETUP:-/opt/ros/jazzy/setup.bash}"

# Prepend $2 to the colon-separated variable named $1 unless it is already there.
_fivebar_prepend() {
    local current="${!1:-}"
    case ":$current:" in
        *":$2:"*) ;;
        *) export "$1=$2${current:+:$current}" ;;
    esac
}

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-7}"

_fivebar_ok=1
if [ -f "$_fivebar_ros_setup" ]; then
    # shellcheck disable=SC1090
    source "$_fivebar_ros_setup"
    if [ -x "$_fivebar_root/.venv/bin/python" ]; then
        # overlay venv (system site packages) with the extra python packages
        export VIRTUAL_ENV="$_fivebar_root/.venv"
        _fivebar_prepend PATH "$VIRTUAL_ENV/bin"
    fi
elif [ -x "$_fivebar_root/.venv/bin/python" ]; then
    export VIRTUAL_ENV="$_fivebar_root/.venv"
    _fivebar_prepend PATH "$VIRTUAL_ENV/bin"
    _fivebar_prepend AMENT_PREFIX_PATH "$VIRTUAL_ENV"
    _fivebar_prepend CMAKE_PREFIX_PATH "$VIRTUAL_ENV"
    if [ -f "$VIRTUAL_ENV/ros2-tools/local_setup.bash" ]; then
        # the ros2 CLI and launch built from source by scripts/setup.sh
        # shellcheck disable=SC1091
        source "$VIRTUAL_ENV/ros2-tools/local_setup.bash"
    fi
else
    echo "fivebar env.sh: no $_fivebar_ros_setup and no .venv yet: run 'make build' first" >&2
    _fivebar_ok=0
fi

if [ "$_fivebar_ok" = 1 ]; then
    unset PYTHONHOME
    hash -r 2>/dev/null
    if [ -f "$_fivebar_root/.venv/colcon-defaults.yaml" ]; then
        export COLCON_DEFAULTS_FILE="$_fivebar_root/.venv/colcon-defaults.yaml"
    fi
    if [ -z "${FIVEBAR_ENV_NO_OVERLAY:-}" ] && [ -f "$_fivebar_root/install/setup.bash" ]; then
        # shellcheck disable=SC1091
        source "$_fivebar_root/install/setup.bash"
    fi
fi

unset -f _fivebar_prepend
unset _fivebar_ros_setup
if [ "$_fivebar_ok" = 1 ]; then
    unset _fivebar_ok _fivebar_root
    true
else
    unset _fivebar_ok _fivebar_root
    false
fi
