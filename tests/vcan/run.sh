#!/usr/bin/env bash
# Run a pytest selection on a real Linux vcan0 (python-can "socketcan").
#
#   tests/vcan/run.sh [pytest args…]          (default selection: tests/vcan)
#
# If this machine's kernel has vcan (/sys/class/net/vcan0 exists, or "ip link add … type vcan" works), the tests
# run here directly. Otherwise a stock Debian kernel boots in QEMU (software emulation; KVM does not boot here),
# shares the host's / read-only over 9p under a tmpfs overlay, brings up vcan0 and runs the host's own Python and
# project inside it (see tests/vcan/init.sh). Exits with pytest's exit code (124: guest timed out, 125: guest
# set-up failed).
#
# Environment:
#   HIL_PYTHON        Python with the project installed (default: <repo>/.venv/bin/python, then /work/venv/bin/python)
#   HIL_VCAN_CACHE    downloads and built images, per kernel version (default: ${XDG_CACHE_HOME:-~/.cache}/hil-vcan)
#   HIL_VCAN_TIMEOUT  wall-clock limit of the guest in seconds (default: 600)
#   HIL_VCAN_MEM      guest memory in MiB (default: 1024)
#   HIL_VCAN_SMP      guest vCPUs (default: 1)
#   HIL_VCAN_QEMU=1   use the guest even if the host has vcan
set -euo pipefail

# All of it in a function: bash then parses the whole script before running it (safe to edit meanwhile).
main() {

    here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
    repo=$(cd "$here/../.." && pwd)
    cache=${HIL_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/hil-vcan}
    timeout_s=${HIL_VCAN_TIMEOUT:-600}
    mem=${HIL_VCAN_MEM:-1024}
    smp=${HIL_VCAN_SMP:-1}
    [ $# -gt 0 ] || set -- tests/vcan

    if [ -n "${HIL_PYTHON:-}" ]; then py=$HIL_PYTHON
    elif [ -x "$repo/.venv/bin/python" ]; then py=$repo/.venv/bin/python
    else py=/work/venv/bin/python
    fi
    [ -x "$py" ] || { echo "run.sh: HIL_PYTHON: no Python at $py" >&2; exit 2; }
    py=$(cd "$(dirname "$py")" && pwd)/$(basename "$py")   # absolute, as the guest sees the same path
    t0=$EPOCHREALTIME
    log() { awk -v now="$EPOCHREALTIME" -v t0="$t0" -v msg="$*" 'BEGIN { printf "vcan[%6.1f s] %s\n", now - t0, msg }'; }
    sudo_=; [ "$(id -u)" -eq 0 ] || sudo_=sudo

    # --- a kernel that already has vcan: no guest --------------------------------------------------------------
    host_has_vcan() {
        [ -e /sys/class/net/vcan0 ] && return 0
        local n=; [ -z "$sudo_" ] || n=-n   # the probe must never prompt for a password
        $sudo_ $n ip link add dev vcantest type vcan 2>/dev/null || return 1
        $sudo_ $n ip link del dev vcantest
    }
    if [ "${HIL_VCAN_QEMU:-0}" != 1 ] && host_has_vcan; then
        if [ ! -e /sys/class/net/vcan0 ]; then
            $sudo_ ip link add dev vcan0 type vcan
        fi
        $sudo_ ip link set up vcan0
        log "host kernel $(uname -r) has vcan: running on vcan0 directly"
        cd "$repo"
        rc=0; HIL_VCAN=1 "$py" -m pytest "$@" || rc=$?
        log "kernel $(uname -r), interface vcan0 (host): pytest exit code $rc"
        exit "$rc"
    fi

    # --- tools from Debian's packages ----------------------------------------------------------------------------
    apt_() { DEBIAN_FRONTEND=noninteractive $sudo_ apt-get -q -o=Dpkg::Use-Pty=0 "$@"; }
    need=()
    command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
    dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q 'install ok installed' || need+=(busybox-static)
    command -v cpio >/dev/null || need+=(cpio)
    if [ ${#need[@]} -gt 0 ]; then
        log "apt-get install ${need[*]}"
        apt_ install -y --no-install-recommends "${need[@]}" >/dev/null \
            || { apt_ update >/dev/null && apt_ install -y --no-install-recommends "${need[@]}" >/dev/null; }
    fi

    # --- kernel (cached per version) -----------------------------------------------------------------------------
    kpkg_of() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'; }
    kpkg=$(kpkg_of)
    [ -n "$kpkg" ] || { apt_ update >/dev/null || true; kpkg=$(kpkg_of); }
    if [ -z "$kpkg" ]; then   # no package lists (offline): the newest kernel already cached
        kpkg=$(ls -1d "$cache"/*/vmlinux 2>/dev/null | sort -V | tail -n 1 | xargs -r dirname | xargs -r basename || true)
        [ -n "$kpkg" ] || { echo "run.sh: cannot resolve linux-image-amd64 and nothing cached in $cache" >&2; exit 2; }
        kpkg=linux-image-$kpkg
    fi
    kver=${kpkg#linux-image-}
    kdir=$cache/$kver
    mkdir -p "$kdir"
    exec 9>"$cache/.lock"
    flock 9   # parallel runs share one build
    modules=(virtio_pci 9pnet_virtio 9p overlay can can_raw can_dev vcan)
    key=$(cat "$here/init.sh" "$here/guestkit.py" /bin/busybox | sha256sum | cut -c1-16)-${modules[*]}
    if [ ! -s "$kdir/vmlinux" ] || [ ! -s "$kdir/initrd.cpio" ] || [ "$(cat "$kdir/initrd.key" 2>/dev/null)" != "$key" ]; then
        if ! ls "$kdir"/"$kpkg"_*.deb >/dev/null 2>&1; then
            log "apt-get download $kpkg"
            (cd "$kdir" && apt_ download "$kpkg" >/dev/null 2>&1) || (cd "$kdir" && apt_ download "$kpkg")
        fi
        work=$(mktemp -d "${TMPDIR:-/tmp}/hil-vcan-build.XXXXXX")
        trap 'rm -rf "$work"' EXIT
        log "unpacking $(basename "$(ls "$kdir"/"$kpkg"_*.deb | tail -n 1)")"
        dpkg -x "$(ls "$kdir"/"$kpkg"_*.deb | tail -n 1)" "$work/pkg"
        moddir=$work/pkg/lib/modules/$kver
        [ -d "$moddir" ] || moddir=$work/pkg/usr/lib/modules/$kver
        "$py" "$here/guestkit.py" vmlinux "$work/pkg/boot/vmlinuz-$kver" "$kdir/vmlinux.new"
        mkdir -p "$work/root/bin"
        "$py" "$here/guestkit.py" modules "$moddir" "$work/root/modules" "${modules[@]}"
        cp /bin/busybox "$work/root/bin/busybox"
        install -m 0755 "$here/init.sh" "$work/root/init"
        (cd "$work/root" && find . | cpio -o -H newc --quiet) > "$kdir/initrd.cpio.new"
        mv "$kdir/vmlinux.new" "$kdir/vmlinux"
        mv "$kdir/initrd.cpio.new" "$kdir/initrd.cpio"
        echo "$key" > "$kdir/initrd.key"
        rm -rf "$work"
        for old in "$cache"/*/; do   # keep only the current kernel version
            [ "${old%/}" = "$kdir" ] || rm -rf "${old%/}"
        done
        log "built $kdir/{vmlinux,initrd.cpio}"
    fi

    flock -u 9

    # --- the guest -----------------------------------------------------------------------------------------------
    res=$(mktemp -d "${TMPDIR:-/tmp}/hil-vcan-run.XXXXXX")
    trap 'rm -rf "$res"' EXIT
    {
        echo '#!/bin/bash'
        echo 'export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin HOME=/tmp HIL_VCAN=1'
        # The guest's /tmp is a tmpfs over the host's, so the repo (and its .venv) may be hidden: mount it again
        # from a 9p share of its own, read-only, at the same path.
        printf 'mkdir -p %q && mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,ro,cache=loose repo %q || exit 2\n' "$repo" "$repo"
        printf 'cd %q || exit 2\n' "$repo"
        # The hypothesis plugin alone costs ~20 s of imports in the guest; @given still works without it.
        printf '{ %q -m pytest -p no:hypothesispytest -p no:cacheprovider' "$py"
        printf ' %q' "$@"
        echo '; echo $? > /hil-vcan/rc; } 2>&1 | tee /hil-vcan/out.log'
        echo 'exit "$(cat /hil-vcan/rc)"'
    } > "$res/job.sh"
    log "booting kernel $kver in QEMU (tcg), vcan0 in the guest, timeout ${timeout_s}s: pytest $*"
    qrc=0
    timeout -k 10 "$timeout_s" qemu-system-x86_64 \
        -accel tcg,thread=multi -cpu max -machine q35 -smp "$smp" -m "$mem" -nographic -no-reboot -nic none \
        -kernel "$kdir/vmlinux" -initrd "$kdir/initrd.cpio" \
        -append "console=ttyS0 quiet loglevel=3 panic=-1" \
        -virtfs local,path=/,mount_tag=host,security_model=none,readonly=on,multidevs=remap \
        -virtfs "local,path=$res,mount_tag=results,security_model=none,multidevs=remap" \
        -virtfs "local,path=$repo,mount_tag=repo,security_model=none,readonly=on,multidevs=remap" \
        < /dev/null | sed -u -e 's/\r$//' -e 's/\x1b\[[0-9;?]*[a-zA-Z]//g' -e 's/\x1bc//g' || qrc=$?
    if [ "$qrc" -eq 124 ] || [ "$qrc" -eq 137 ]; then
        log "guest timed out after ${timeout_s}s (kernel $kver, vcan0)"
        exit 124
    fi
    if [ ! -s "$res/rc" ]; then
        log "guest gave no exit code (QEMU exit $qrc; kernel $kver, vcan0)"
        exit 125
    fi
    rc=$(cat "$res/rc")
    log "kernel $kver (QEMU guest), interface vcan0: pytest exit code $rc"
    exit "$rc"
}

main "$@"
