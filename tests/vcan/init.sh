#!/bin/busybox sh
# /init of the vcan guest (built into the initramfs by tests/vcan/run.sh).
# Loads the modules listed in /modules/order, mounts the host's / read-only (9p tag "host") under a tmpfs
# overlay, mounts the writable 9p share "results" at /hil-vcan inside it, brings up vcan0, runs
# /hil-vcan/job.sh (written by the host) in a chroot with the host's own bash, and powers off.
# The exit code goes to the console as "HIL-VCAN-EXIT=<rc>" and to /hil-vcan/rc (written by job.sh).
/bin/busybox --install -s /bin
export PATH=/bin

die() {
    echo "HIL-VCAN-INIT-FAILED: $*"
    echo "HIL-VCAN-EXIT=125"
    poweroff -f
    sleep 5
    reboot -f
}

mkdir -p /proc /sys /dev /host /rw /newroot
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules/order); do
    insmod "/modules/$m" || die "insmod $m"
done

OPTS=trans=virtio,version=9p2000.L,msize=512000
mount -t 9p -o "$OPTS,ro,cache=loose" host /host || die "mount 9p host"
mount -t tmpfs -o size=512m tmpfs /rw || die "mount tmpfs"
mkdir -p /rw/upper /rw/work
mount -t overlay overlay -o lowerdir=/host,upperdir=/rw/upper,workdir=/rw/work /newroot || die "mount overlay"
# proc/sys/dev go onto the overlay root: mounted on the 9p tree they did not survive the chroot.
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mkdir -p /newroot/tmp /newroot/hil-vcan
mount -t tmpfs tmpfs /newroot/tmp
mount -t 9p -o "$OPTS" results /newroot/hil-vcan || die "mount 9p results"

ip link set lo up
# busybox ip may not know "type vcan"; the host's iproute2 inside the root does.
chroot /newroot /bin/sh -c 'PATH=/usr/sbin:/usr/bin:/sbin:/bin; ip link add dev vcan0 type vcan && ip link set up vcan0' \
    || die "ip link add dev vcan0 type vcan"

echo
echo "HIL-VCAN-GUEST: kernel $(uname -r), interface vcan0 up"
chroot /newroot /bin/bash /hil-vcan/job.sh
rc=$?
sync
echo "HIL-VCAN-EXIT=$rc"
umount /newroot/hil-vcan
poweroff -f
sleep 5
reboot -f
