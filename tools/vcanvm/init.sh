#!/bin/busybox sh
# PID 1 of the vcan-vm guest (packed into the initramfs by tools/vcan-vm).
#
# Loads the modules listed in /lib/modules/load.list, mounts the host's root
# filesystem (9p, read-only) under a tmpfs overlay, mounts the control
# directory (9p tag "ctl") and the --rw directories listed in ctl/mounts,
# brings up lo and vcan0, then runs ctl/run.sh chrooted into the overlay.
# Markers in the control directory tell the host how far it got:
#   ctl/booted   the control directory is mounted (sign of life)
#   ctl/started  the command is about to start
#   ctl/status   the command's exit status (written by run.sh)
# Anything that goes wrong is logged to the serial console (ctl/console.log).

/bin/busybox mkdir -p /proc /sys /dev /usr/bin /usr/sbin /sbin
/bin/busybox --install -s
export PATH=/usr/sbin:/usr/bin:/sbin:/bin

mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev

say() { echo "vcan-vm-init: $*" >/dev/console; }
timing=""
stamp() { timing="$timing $1=$(cut -d' ' -f1 /proc/uptime)"; }  # guest uptime per stage, for -v
stamp init
die() { say "FATAL: $*"; sync; reboot -f; sleep 10; }

# virtio_mmio takes its devices from the kernel command line; modprobe would
# forward "virtio_mmio.device=..." but busybox insmod does not.
mmio_args=""
rootcache=""
for arg in $(cat /proc/cmdline); do
    case "$arg" in
        virtio_mmio.device=*) mmio_args="$mmio_args device=${arg#virtio_mmio.device=}" ;;
        vcanvm.rootcache=*) rootcache=",cache=${arg#vcanvm.rootcache=}" ;;
    esac
done
while read -r mod; do
    case "$mod" in
        virtio_mmio.ko) insmod "/lib/modules/$mod" $mmio_args ;;
        *) insmod "/lib/modules/$mod" ;;
    esac || say "insmod $mod failed"
done </lib/modules/load.list

stamp modules
P9OPTS=trans=virtio,version=9p2000.L,msize=512000

# The first 9p mount sometimes fails with "no channels available" while the
# virtio devices are still being probed: retry for a while.
mkdir -p /ctl
n=0
until mount -t 9p -o "$P9OPTS" ctl /ctl 2>/dev/null; do
    n=$((n + 1))
    [ $n -ge 200 ] && die "cannot mount the control directory"
    sleep 0.05
done
: >/ctl/booted

mkdir -p /lower /upper /newroot
mount -t 9p -o "$P9OPTS,ro$rootcache" hostroot /lower || die "cannot mount the host root"
mount -t tmpfs -o mode=0755 upper /upper || die "cannot mount the overlay tmpfs"
mkdir -p /upper/data /upper/work
mount -t overlay -o lowerdir=/lower,upperdir=/upper/data,workdir=/upper/work overlay /newroot \
    || die "cannot mount the overlay"

mkdir -p /newroot/proc /newroot/sys /newroot/dev /newroot/tmp /newroot/run/vcan-vm
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts -o newinstance,ptmxmode=0666 devpts /newroot/dev/pts
mount -t tmpfs -o mode=1777 shm /newroot/dev/shm
mount --bind /ctl /newroot/run/vcan-vm

# --rw directories: "TAG PATH" per line, parents before children.
if [ -f /ctl/mounts ]; then
    while read -r tag path; do
        mkdir -p "/newroot$path"
        mount -t 9p -o "$P9OPTS,rw" "$tag" "/newroot$path" || die "cannot mount $path read-write"
    done </ctl/mounts
fi

stamp mounts
hostname vcan-vm
ip link set lo up
ip link add dev vcan0 type vcan || die "cannot create vcan0"
ip link set up vcan0 || die "cannot bring up vcan0"

stamp vcan0
echo "guest uptime (s):$timing" >/ctl/timing
: >/ctl/started
chroot /newroot /bin/sh /run/vcan-vm/run.sh
rc=$?
[ -f /ctl/status ] || { echo "$rc" >/ctl/status.tmp; mv /ctl/status.tmp /ctl/status; }
sync
reboot -f
