#!/usr/bin/env bash
# Remove the youbotloc services. Keeps /etc/youbotloc (config) and /var/lib/youbotloc (models,
# sessions) unless --purge, which also removes them and the youbotloc user.
#
#   sudo deploy/uninstall.sh [--purge] [--prefix /opt/youbotloc] [--root DIR]
set -euo pipefail
prefix=/opt/youbotloc
root=""
purge=0
user=youbotloc
while [ $# -gt 0 ]; do
    case "$1" in
        --purge) purge=1 ;;
        --prefix) prefix="${2:?}"; shift ;;
        --root) root="${2:?}"; shift ;;
        -h|--help) sed -n '2,6p' "$0"; exit 0 ;;
        *) echo "uninstall.sh: error: unknown option $1" >&2; exit 2 ;;
    esac
    shift
done
if [ -z "$root" ] && [ "$(id -u)" != 0 ]; then
    echo "uninstall.sh: error: run as root (sudo), or use --root DIR" >&2; exit 2
fi
units="$root/etc/systemd/system"
names=(youbotloc.service youbotloc-shim.service)
if [ -z "$root" ]; then
    for u in "${names[@]}"; do
        systemctl disable --now "$u" 2>/dev/null || true
    done
    systemctl stop 'youbotloc-record@*.service' 2>/dev/null || true
fi
rm -f "$units/youbotloc.service" "$units/youbotloc-shim.service" "$units/youbotloc-record@.service"
rm -rf "$units/youbotloc.service.d"
rm -f "$root/etc/udev/rules.d/99-youbotloc.rules"
rm -rf "$root$prefix/venv"
rmdir "$root$prefix" 2>/dev/null || true
if [ "$purge" = 1 ]; then
    rm -rf "$root/etc/youbotloc" "$root/var/lib/youbotloc" "$root/var/cache/youbotloc"
    if [ -z "$root" ] && id -u "$user" >/dev/null 2>&1; then
        userdel "$user" || true
    fi
    echo "uninstall.sh: removed youbotloc, its config, models, sessions and user"
else
    echo "uninstall.sh: removed the services; kept $root/etc/youbotloc and $root/var/lib/youbotloc (--purge removes them)"
fi
if [ -z "$root" ]; then
    systemctl daemon-reload
    command -v udevadm >/dev/null && udevadm control --reload || true
fi
