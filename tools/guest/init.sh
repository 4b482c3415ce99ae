#!/bin/busybox sh
# /init of the throwaway vcan guest (built on the fly by tools/vcan-guest; see docs/socketcan-ci.md).
#
# 1. busybox applets, /proc /sys /dev
# 2. insmod the modules listed in /modules.order (dependencies first, computed by the host script)
# 3. host / over 9p (read-only) + a tmpfs upper layer = a writable overlay at /mnt/root
#    (writes stay in guest RAM; the host is never written except the result share)
# 4. the host's result dir (writable 9p) at /mnt/root/vcan-guest-result
# 5. lo + vcan interfaces up, chroot, run /vcan-guest.cmd, write its exit code, power off.
# The host script reads the exit code from the result share and, as a fallback, from the
# "VCAN-GUEST-EXIT=<rc>" line on the serial console.
/bin/busybox mkdir -p /bin /sbin /usr/bin /usr/sbin
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin

say() { echo "vcan-guest: $*"; }
die() { say "FATAL: $*"; echo "VCAN-GUEST-EXIT=125"; sync; poweroff -f; reboot -f; }

mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev

for m in $(cat /modules.order); do
    insmod "/lib/modules/$m" || die "insmod $m failed"
done

mkdir -p /mnt/host /mnt/rw /mnt/root
MSIZE=$(cat /msize)
mount -t 9p -o trans=virtio,version=9p2000.L,ro,msize=$MSIZE,cache=loose hostroot /mnt/host \
    || die "cannot mount the host root over 9p (mount_tag hostroot)"
mount -t tmpfs -o mode=0755 rw /mnt/rw || die "tmpfs"
mkdir -p /mnt/rw/upper /mnt/rw/work
mount -t overlay -o lowerdir=/mnt/host,upperdir=/mnt/rw/upper,workdir=/mnt/rw/work overlay /mnt/root \
    || die "cannot mount the overlay over the host root"
R=/mnt/root
mkdir -p $R/vcan-guest-result
mount -t 9p -o trans=virtio,version=9p2000.L,msize=$MSIZE result $R/vcan-guest-result \
    || die "cannot mount the result share (mount_tag result)"
mount -t proc proc $R/proc
mount -t sysfs sys $R/sys
mount -t devtmpfs dev $R/dev
mkdir -p $R/dev/pts $R/dev/shm
mount -t devpts devpts $R/dev/pts
mount -t tmpfs -o mode=1777 shm $R/dev/shm
mount -t tmpfs -o mode=0755 run $R/run

ip link set lo up || die "lo"
for i in $(cat /vcan.list); do
    ip link add dev "$i" type vcan || die "ip link add $i type vcan"
    ip link set "$i" up || die "ip link set $i up"
done
cp /vcan-guest.cmd $R/vcan-guest.cmd
say "ready: $(uname -r), interfaces: $(cat /vcan.list | tr '\n' ' ')"

chroot $R /bin/sh /vcan-guest.cmd
rc=$?
echo "$rc" > $R/vcan-guest-result/exit-code
sync
umount $R/vcan-guest-result
echo "VCAN-GUEST-EXIT=$rc"
poweroff -f
reboot -f
