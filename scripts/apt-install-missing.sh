# Sourced by scripts/ensure-*.sh: install_missing CODE WHAT PACKAGE... installs the Debian packages
# named (none: nothing to do) with apt-get as root; otherwise it prints one line saying what WHAT
# needs and how to install it, and exits CODE.
install_missing() {
    local code=$1 what=$2
    shift 2
    [ $# -eq 0 ] && return 0
    if [ "$(id -u)" -ne 0 ]; then
        echo "$what needs system packages: $*. Install them with: sudo apt-get install -y $*" >&2
        exit "$code"
    fi
    echo "installing system packages: $*"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "$@" >/dev/null
}
