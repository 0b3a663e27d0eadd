#!/usr/bin/env bash
# Set up youbotloc in ./.venv and run it.
#   ./install.sh demo   install, then run the demo on the simulated youBot (no hardware, no network)
#   ./install.sh test   install with the test tools, then run the test suite
#   ./install.sh        install only
# Torch: a torch that already imports (JetPack's NVIDIA build on a Jetson, through
# --system-site-packages) is kept and never replaced. Otherwise the CPU build is installed
# (torch==2.13.0 from this machine's wheel cache, else from the PyTorch CPU index).
set -euo pipefail
cd "$(dirname "$0")"
action="${1:-install}"
venv="${YOUBOTLOC_VENV:-.venv}"
py="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
    if [ -n "${YOUBOTLOC_SYSTEM_SITE_PACKAGES:-}" ] || "$py" -c "import torch" 2>/dev/null; then
        "$py" -m venv --system-site-packages "$venv"   # keep the system (JetPack) torch
    else
        "$py" -m venv "$venv"
    fi
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)

if "$venv/bin/python" -c "import torch" 2>/dev/null; then
    echo "install.sh: keeping torch $("$venv/bin/python" -c 'import torch; print(torch.__version__)')"
else
    echo "install.sh: installing the CPU build of torch"
    "${pip[@]}" install "torch==2.13.0" 2>/dev/null \
        || "${pip[@]}" install "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu
fi

# plot and bag: the offline tools' matplotlib, rosbags and mcap (the Jetson runtime,
# deploy/install.sh, installs without them)
extras="onnx,plot,bag,viewer"
if [ "$action" = test ]; then
    extras="onnx,plot,bag,viewer,test,bench,pretrained,ros2"
    # The time-sync tests run a real chrony server (and one under faketime); the service tests
    # use systemd-analyze. Install them where we may; without them those tests are skipped.
    missing=()
    command -v chronyd >/dev/null || missing+=(chrony)
    [ -e /usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1 ] || ls /usr/lib/*/faketime/libfaketime.so.1 >/dev/null 2>&1 || missing+=(faketime)
    command -v systemd-analyze >/dev/null || missing+=(systemd)
    if [ ${#missing[@]} -gt 0 ]; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            echo "install.sh: apt-get install ${missing[*]}"
            apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
        else
            echo "install.sh: not installing ${missing[*]} (needs root); their tests will be skipped" >&2
        fi
    fi
fi
"${pip[@]}" install -e ".[$extras]"

case "$action" in
    demo) exec "$venv/bin/youbotloc" demo "${@:2}" ;;
    test) exec "$venv/bin/python" -m pytest "${@:2}" ;;
    install) echo "install.sh: done; run $venv/bin/youbotloc --help" ;;
    *) echo "install.sh: unknown action '$action' (demo, test, or nothing)" >&2; exit 2 ;;
esac
