#!/usr/bin/env bash
# Install youbotloc as a system service on the Jetson (or the shim on the youBot PC).
# Idempotent: run it again after 'git pull' to update; an existing /etc/youbotloc/robot.yaml and
# model are kept unless you pass new ones.
#
#   sudo deploy/install.sh --model models/lab.pt            # Jetson: runtime service
#   sudo deploy/install.sh --shim                           # youBot PC: the shim service
#
# Options:
#   --model FILE     model (.pt or .onnx) to install into /var/lib/youbotloc/models/
#   --map FILE       map (youbotloc map build) to install there too: robot.yaml's
#                    runtime.localizer is switched on and pinned to its SHA-256
#   --config FILE    robot.yaml to install (default: deploy/robot.yaml, only if none is there)
#   --force-config   replace an existing /etc/youbotloc/robot.yaml (the old one is kept as .bak)
#   --shim           install and start youbotloc-shim.service instead of youbotloc.service
#   --ethercat MODE  auto (default: when robot.yaml uses the ethercat plugin), yes or no:
#                    give the runtime CAP_NET_RAW through a drop-in
#   --no-start       install and enable, but do not (re)start the service
#   --prefix DIR     where the virtualenv goes (default /opt/youbotloc)
#   --root DIR       stage everything below DIR: no user, pip, udevadm or systemctl (packaging
#                    and tests)
#   --no-venv        skip the virtualenv (with --root, or to manage it yourself)
#
# Torch: on a Jetson, JetPack's CUDA build of torch (and onnxruntime-gpu) are system packages;
# the virtualenv is made with --system-site-packages so they are used, and pip is never asked
# to install torch or onnxruntime when one already imports.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
src="$(cd "$here/.." && pwd)"
prefix=/opt/youbotloc
root=""
model=""
map=""
config=""
force_config=0
shim=0
ethercat=auto
start=1
venv=1
user=youbotloc
py="${PYTHON:-python3}"

die() { echo "install.sh: error: $*" >&2; exit 2; }
say() { echo "install.sh: $*"; }

# runtime.model of a robot.yaml (block style: a top-level "runtime:" with its keys indented;
# only keys at the section's own indentation count, not those of fusion: or pose_guard:)
config_model() {
    awk '/^[^[:space:]#]/ { inrt = ($0 ~ /^runtime:[[:space:]]*(#.*)?$/); ind = ""; next }
         inrt && ind == "" && /^[[:space:]]+[^[:space:]#]/ { ind = $0; sub(/[^[:space:]].*/, "", ind) }
         inrt && index($0, ind "model:") == 1 {
             v = substr($0, length(ind) + 7); sub(/^[[:space:]]*/, "", v); sub(/[[:space:]]+#.*$/, "", v)
             gsub(/^["\047]|["\047]$/, "", v); print v; exit }' "$1"
}
# the robot.yaml with runtime.model set to $2 (the line replaced, added, or a runtime section
# appended), comments and everything else kept
set_config_model() {
    awk -v m="$2" '
        function put() { if (!done) { print (ind == "" ? "  " : ind) "model: " m; done = 1 } }
        /^[^[:space:]#]/ { if (inrt) put(); inrt = ($0 ~ /^runtime:[[:space:]]*(#.*)?$/); ind = ""
                           if (inrt) seen = 1
                           print; next }
        inrt && ind == "" && /^[[:space:]]+[^[:space:]#]/ { ind = $0; sub(/[^[:space:]].*/, "", ind) }
        inrt && !done && index($0, ind "model:") == 1 {
            c = ""; if (match($0, /[[:space:]]+#.*$/)) c = substr($0, RSTART)
            print ind "model: " m c; done = 1; next }
        { print }
        END { if (inrt) put(); else if (!seen) { print "runtime:"; print "  model: " m } }' "$1"
}

while [ $# -gt 0 ]; do
    case "$1" in
        --model) model="${2:?--model needs a file}"; shift ;;
        --map) map="${2:?--map needs a file}"; shift ;;
        --config) config="${2:?--config needs a file}"; shift ;;
        --force-config) force_config=1 ;;
        --shim) shim=1 ;;
        --ethercat) ethercat="${2:?--ethercat needs auto, yes or no}"; shift ;;
        --no-start) start=0 ;;
        --prefix) prefix="${2:?}"; shift ;;
        --root) root="${2:?}"; shift ;;
        --no-venv) venv=0 ;;
        -h|--help) sed -n '2,26p' "$0"; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
    shift
done
case "$ethercat" in auto|yes|no) ;; *) die "--ethercat must be auto, yes or no" ;; esac
[ -z "$model" ] || [ -f "$model" ] || die "model file $model not found"
[ -z "$map" ] || [ -f "$map" ] || die "map file $map not found"
[ -z "$config" ] || [ -f "$config" ] || die "config file $config not found"
if [ -z "$root" ] && [ "$(id -u)" != 0 ]; then
    die "run as root (sudo), or stage with --root DIR"
fi
staged() { [ -n "$root" ]; }

etc="$root/etc/youbotloc"
state="$root/var/lib/youbotloc"
units="$root/etc/systemd/system"
rules="$root/etc/udev/rules.d"
venvdir="$root$prefix/venv"

# 1. the system user (owns /var/lib/youbotloc; video and dialout for the camera and serial)
if ! staged; then
    if ! id -u "$user" >/dev/null 2>&1; then
        say "creating system user $user"
        useradd --system --user-group --home-dir /var/lib/youbotloc --no-create-home \
            --shell /usr/sbin/nologin --comment "youbotloc runtime" "$user"
    fi
    for g in video dialout; do
        getent group "$g" >/dev/null && usermod -a -G "$g" "$user"
    done
fi

# 2. folders
install -d -m 0750 "$etc" "$state" "$state/models" "$state/sessions"
install -d -m 0755 "$units" "$rules"
if ! staged; then
    chown root:"$user" "$etc"
    chown "$user:$user" "$state" "$state/models" "$state/sessions"
fi

# 3. the virtualenv, keeping JetPack's torch / onnxruntime
if [ "$venv" = 1 ]; then
    if [ ! -x "$venvdir/bin/python" ]; then
        say "creating $venvdir (with system site packages: JetPack torch stays in use)"
        "$py" -m venv --system-site-packages "$venvdir"
    fi
    pip=("$venvdir/bin/python" -m pip --disable-pip-version-check -q)
    extras=""   # the runtime only: never the offline tools' plot and bag extras
    if "$venvdir/bin/python" -c "import onnxruntime" 2>/dev/null; then
        say "keeping onnxruntime $("$venvdir/bin/python" -c 'import onnxruntime as o; print(o.__version__, o.get_available_providers())')"
        "${pip[@]}" install "onnx>=1.15"
    else
        extras="onnx"
    fi
    if grep -Eq '^[[:space:]]*plugin:[[:space:]]*ethercat' "${config:-$here/robot.yaml}" 2>/dev/null \
        || [ "$ethercat" = yes ]; then
        extras="${extras:+$extras,}ethercat"
    fi
    say "installing youbotloc from $src${extras:+ [$extras]}"
    "${pip[@]}" install --upgrade "$src${extras:+[$extras]}"
    if "$venvdir/bin/python" -c "import torch" 2>/dev/null; then
        say "torch $("$venvdir/bin/python" -c 'import torch; print(torch.__version__, "cuda" if torch.cuda.is_available() else "cpu")')"
    elif [ "$shim" = 0 ]; then
        say "WARNING: no torch in $venvdir: use an .onnx model (youbotloc export) or install the JetPack torch wheel" >&2
    fi
fi

# 4. config and model
cfg_dst="$etc/robot.yaml"
if [ -e "$cfg_dst" ] && [ "$force_config" = 0 ]; then
    [ -z "$config" ] || say "keeping existing $cfg_dst (pass --force-config to replace it)"
else
    if [ -e "$cfg_dst" ]; then cp -p "$cfg_dst" "$cfg_dst.bak"; say "old config saved as $cfg_dst.bak"; fi
    install -m 0640 "${config:-$here/robot.yaml}" "$cfg_dst"
    say "installed $cfg_dst"
fi
staged || chown root:"$user" "$cfg_dst"
if [ -n "$model" ]; then
    ext="${model##*.}"
    dst="$state/models/model.$ext"
    if ! cmp -s "$model" "$dst" 2>/dev/null; then
        install -m 0640 "$model" "$dst"
        say "installed model $dst"
    fi
    staged || chown "$user:$user" "$dst"
    # the config runs what was installed: runtime.model names $dst (the service path)
    run_dst="/var/lib/youbotloc/models/model.$ext"
    if grep -Eq '^runtime:[[:space:]]*[^[:space:]#]' "$cfg_dst"; then
        die "$cfg_dst: write runtime as a block (runtime: then indented keys) or set runtime.model: $run_dst yourself"
    fi
    was="$(config_model "$cfg_dst")"
    if [ "$was" != "$run_dst" ]; then
        tmpcfg="$(mktemp "$cfg_dst.XXXXXX")"
        set_config_model "$cfg_dst" "$run_dst" > "$tmpcfg"
        chmod 0640 "$tmpcfg"
        mv -f "$tmpcfg" "$cfg_dst"
        staged || chown root:"$user" "$cfg_dst"
        say "$cfg_dst: runtime.model ${was:-(unset)} -> $run_dst"
    fi
fi

if [ -n "$map" ]; then
    map_dst="$state/models/map.npz"
    if ! cmp -s "$map" "$map_dst" 2>/dev/null; then
        install -m 0640 "$map" "$map_dst"
        say "installed map $map_dst"
    fi
    staged || chown "$user:$user" "$map_dst"
    # robot.yaml's runtime.localizer names it and pins its content (comments kept: ruamel)
    if [ -x "$venvdir/bin/python" ]; then cfgpy=("$venvdir/bin/python"); else cfgpy=(env PYTHONPATH="$src" "$py"); fi
    tmpcfg="$(mktemp "$cfg_dst.XXXXXX")"
    "${cfgpy[@]}" - "$cfg_dst" "/var/lib/youbotloc/models/map.npz" "$(sha256sum "$map_dst" | cut -d' ' -f1)" > "$tmpcfg" <<'PY' || { rm -f "$tmpcfg"; die "$cfg_dst: could not set runtime.localizer (fix the file, then run again)"; }
import sys
from ruamel.yaml import YAML
yaml = YAML()
path, where, sha = sys.argv[1:4]
with open(path, encoding="utf-8") as f:
    doc = yaml.load(f) or {}
loc = doc.setdefault("runtime", {}).setdefault("localizer", {})
loc["enabled"], loc["map"], loc["map_sha256"] = True, where, sha
yaml.dump(doc, sys.stdout)
PY
    chmod 0640 "$tmpcfg"; mv -f "$tmpcfg" "$cfg_dst"
    staged || chown root:"$user" "$cfg_dst"
    say "$cfg_dst: runtime.localizer on, map /var/lib/youbotloc/models/map.npz pinned"
fi

# the shim link's pre-shared key (robot.yaml names it in the base/arm shim params and shim.key):
# made here on the youBot PC (--shim) when missing; the Jetson needs a copy of that same file
keyfile="$(awk '/^[[:space:]]*#/ {next}
               /^[[:space:]]*key:[[:space:]]*\//{print $2; exit}
               /key:[[:space:]]*\// {sub(/.*key:[[:space:]]*/, ""); sub(/[,} ].*/, ""); print; exit}' "$cfg_dst")"
if [ -n "$keyfile" ] && [ ! -e "$root$keyfile" ]; then
    if [ "$shim" = 1 ]; then
        if [ -x "$venvdir/bin/youbotloc" ]; then keygen=("$venvdir/bin/youbotloc")
        else keygen=(env PYTHONPATH="$src" "$py" -m youbotloc); fi
        "${keygen[@]}" shim keygen --out "$root$keyfile" >/dev/null \
            || die "could not make the shim key $root$keyfile"
        staged || chown "$user:$user" "$root$keyfile"
        say "made the shim key $root$keyfile (mode 0600): copy it to the Jetson, same path, owner $user"
    else
        say "WARNING: $cfg_dst names the shim key $keyfile, which is missing: copy it from the youBot PC (made there by install.sh --shim), mode 0600, owner $user" >&2
    fi
fi

# ROS 2 for the ros2 sink: systemd does not source setup.bash, so keep its environment in
# /etc/youbotloc/environment (made once from the newest /opt/ros/<distro>; edit it freely)
envfile="$etc/environment"
if [ ! -e "$envfile" ]; then
    ros_setup="$(ls -d "$root"/opt/ros/*/setup.bash 2>/dev/null | sort | tail -n 1 || true)"
    if [ -n "$ros_setup" ]; then
        # shellcheck disable=SC1090
        (set +u; source "$ros_setup" >/dev/null 2>&1; env) \
            | grep -E '^(PYTHONPATH|LD_LIBRARY_PATH|AMENT_PREFIX_PATH|ROS_[A-Z_]+|RMW_IMPLEMENTATION|CMAKE_PREFIX_PATH)=' \
            > "$envfile" || true
        chmod 0640 "$envfile"
        say "wrote $envfile from $ros_setup (the ros2 sink needs it)"
    fi
fi

# 5. units, drop-ins and udev rules (only rewritten when they changed)
put() {  # put SRC DST MODE
    if ! cmp -s "$1" "$2" 2>/dev/null; then install -m "$3" "$1" "$2"; say "installed $2"; changed=1; fi
}
changed=0
if [ "$prefix" != /opt/youbotloc ]; then
    tmpd="$(mktemp -d)"; trap 'rm -rf "$tmpd"' EXIT
    for u in youbotloc.service youbotloc-record@.service youbotloc-shim.service; do
        sed "s|/opt/youbotloc/venv|$prefix/venv|g" "$here/$u" > "$tmpd/$u"
    done
    unitsrc="$tmpd"
else
    unitsrc="$here"
fi
for u in youbotloc.service youbotloc-record@.service youbotloc-shim.service; do
    put "$unitsrc/$u" "$units/$u" 0644
done
dropin="$units/youbotloc.service.d"
want_ethercat=0
if [ "$ethercat" = yes ] || { [ "$ethercat" = auto ] && grep -Eq '^[[:space:]]*plugin:[[:space:]]*ethercat' "$cfg_dst"; }; then
    want_ethercat=1
fi
if [ "$want_ethercat" = 1 ]; then
    install -d -m 0755 "$dropin"
    put "$here/ethercat.conf" "$dropin/ethercat.conf" 0644
elif [ -e "$dropin/ethercat.conf" ]; then
    rm -f "$dropin/ethercat.conf"; rmdir "$dropin" 2>/dev/null || true
    say "removed the EtherCAT drop-in (robot.yaml does not use ethercat)"; changed=1
fi
rules_changed=0
if ! cmp -s "$here/99-youbotloc.rules" "$rules/99-youbotloc.rules" 2>/dev/null; then
    install -m 0644 "$here/99-youbotloc.rules" "$rules/99-youbotloc.rules"
    say "installed $rules/99-youbotloc.rules"; rules_changed=1
fi

if staged; then
    say "staged into $root (no user, udev or systemd changes)"
    exit 0
fi

# 6. activate
if [ "$rules_changed" = 1 ] && command -v udevadm >/dev/null; then
    udevadm control --reload
    udevadm trigger --subsystem-match=video4linux --subsystem-match=tty --subsystem-match=net || true
fi
systemctl daemon-reload
service=youbotloc.service
[ "$shim" = 1 ] && service=youbotloc-shim.service
if [ "$shim" = 0 ]; then
    "$venvdir/bin/youbotloc" -c "$cfg_dst" plugins >/dev/null \
        || die "$cfg_dst does not load: fix it, then run install.sh again"
fi
systemctl enable "$service"
if [ "$start" = 1 ]; then
    systemctl restart "$service"
    say "started $service: follow it with  journalctl -u ${service%.service} -f"
    systemctl --no-pager --lines=0 status "$service" || true
else
    say "enabled $service (not started)"
fi
