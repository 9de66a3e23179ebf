#!/bin/sh
# Runs inside the guest (in the chroot, or as vmjob.service under systemd). Inputs in /vmjob, written by
# the host: env.sh (exports), cmd.sh (the command). Outputs in /vmjob: output (stdout+stderr of the
# command), rc (its exit code; 124 = timed out in the guest), times (guest uptime at job start / end).
J=/vmjob
exec >"$J/output" 2>&1 </dev/null
. "$J/env.sh"
read -r up _ </proc/uptime
echo "job_start $up" >"$J/times"
ip link set lo up
# The emulated CPU is ~15-40x slower than the host: a daemon that keeps up natively lags here. The suites
# that need every frame (the identity, the fault counts) turn load shedding off and rely on this 8 MiB
# default receive buffer (~10000 CAN frames at 768 B each); the shedding suite lowers it for one daemon.
echo 8388608 >/proc/sys/net/core/rmem_default
echo 8388608 >/proc/sys/net/core/rmem_max
if [ "${VMJOB_VCAN:-1}" = 1 ]; then
    ip link add dev vcan0 type vcan && ip link set up vcan0 || echo "vm: vcan0 setup FAILED"
fi
cd "$VMJOB_CWD" || { echo "vm: cannot cd to $VMJOB_CWD"; echo 125 >"$J/rc"; sync; exit 0; }
timeout -k 5 "$VMJOB_TIMEOUT" /bin/sh "$J/cmd.sh"
rc=$?
read -r up _ </proc/uptime
echo "job_end $up" >>"$J/times"
echo "$rc" >"$J/rc.tmp" && mv "$J/rc.tmp" "$J/rc"
sync
exit 0
