#!/usr/bin/env bash
# tools/vcan_vm.sh — run a command where a real SocketCAN bus `vcan0` is up.
#
# Usage:
#   tools/vcan_vm.sh [--timeout S] [--keep] -- CMD...
#   tools/vcan_vm.sh -- .venv/bin/python -m pytest test/vcan -q     # the vcan tier
#
# * If this host already has /sys/class/net/vcan0 (a workstation whose kernel
#   has vcan), CMD runs here directly, in the repo root.
# * Otherwise (CI: the kernel has no CAN) CMD runs inside a small VM: qemu (TCG,
#   software emulation) booting Debian's generic kernel /boot/vmlinuz-*-amd64
#   via virtme-ng `vng` over the host's own root file system, read-only, so the
#   same venv, repo and colcon install/ are used at the same paths (build
#   install/ on the host first: the guest cannot write the repo).  In the guest:
#   vcan0 is created and up; HOME, TMPDIR, ROS_HOME, ROS_LOG_DIR, XDG_*,
#   MPLCONFIGDIR and HYPOTHESIS_STORAGE_DIRECTORY point at writable dirs;
#   PYTHONDONTWRITEBYTECODE=1; PYTEST_ADDOPTS gets "-p no:cacheprovider";
#   ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; ROS_DOMAIN_ID, PATH, VIRTUAL_ENV,
#   PYTHON*, PYTEST_*, ROS_*/RMW_*/AMENT_*/COLCON_*, LD_LIBRARY_PATH, ... are
#   passed through from the host, after sourcing install/setup.bash if it
#   exists (done on the host: same paths, and a python start costs ~10 s in TCG).
#   CMD's stdout/stderr go to files in a host folder (the VM's --rwdir), are
#   shown live on this script's stdout/stderr, and CMD's exit code is ours.
#   Exit 124: timed out; 125: the VM did not boot/run CMD (a message says why).
#
# Options / environment:
#   --timeout S           wall-clock limit for the whole run, boot included (default 1800)
#   --keep                keep the results folder (always kept when the VM run fails)
#   VCAN_VM_KERNEL=PATH   kernel to boot (default: newest /boot/vmlinuz-*-amd64 with vcan.ko)
#   VCAN_VM_CPUS=N        guest CPUs (default: host CPUs, at most 4)
#   VCAN_VM_MEMORY=SIZE   guest memory (default 2G)
#   VCAN_VM_KVM=1         try KVM (on these nested machines a KVM guest hangs at boot: off)
#   VCAN_VM_FORCE=1       use the VM even if the host has vcan0
#   Faster pytest start in the guest: PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 (passed through).
#
# Needs (Debian): qemu-system-x86 linux-image-amd64 busybox-static iproute2 kmod
#   can-utils (coreutils: timeout, stdbuf); pip: virtme-ng (in .venv).
set -uo pipefail

# Everything is in functions called from the last line: bash has parsed the
# whole file before running any of it, so editing this script while a run is
# under way cannot derail that run (on the host or in a guest).

die() { echo "vcan_vm: $*" >&2; exit 125; }

# ----------------------------------------------------------------- guest side
# Runs inside the VM as `vcan_vm.sh --guest OUT`; OUT is the shared --rwdir.
guest_main() {
    local out=$2 g rc
    # shellcheck source=/dev/null
    source "$out/env.sh" || { echo "vcan_vm(guest): cannot read $out/env.sh" >&2; exit 125; }
    date +%s.%N >"$out/t_guest_start"
    fail() { echo "vcan_vm(guest): $*" >>"$out/stderr.log"; echo "$*" >"$out/guest_error"; exit 125; }
    {
        modprobe -a vcan can_raw &&
            ip link add dev vcan0 type vcan && ip link set up vcan0 &&
            ip link set up lo
    } >>"$out/setup.log" 2>&1 || fail "could not bring up vcan0 (see $out/setup.log)"

    # The root FS (host's) is read-only; the guest's /tmp is a private,
    # writable overlay (nothing written there reaches the host).  ROS logs go
    # to OUT so they can be read on the host after a failure (--keep).
    g=$(mktemp -d /tmp/vcan_vm_guest.XXXXXX) || fail "guest /tmp is not writable"
    mkdir -p "$g/home" "$g/tmp" "$g/cache" "$g/config" "$g/data" "$g/mpl" \
        "$g/hypothesis" "$out/ros_home" "$out/ros_log"
    export HOME="$g/home" TMPDIR="$g/tmp" XDG_CACHE_HOME="$g/cache" \
        XDG_CONFIG_HOME="$g/config" XDG_DATA_HOME="$g/data" MPLCONFIGDIR="$g/mpl" \
        HYPOTHESIS_STORAGE_DIRECTORY="$g/hypothesis" \
        ROS_HOME="$out/ros_home" ROS_LOG_DIR="$out/ros_log" \
        PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
        ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export PYTEST_ADDOPTS="-p no:cacheprovider${PYTEST_ADDOPTS:+ $PYTEST_ADDOPTS}"
    unset ROS_LOCALHOST_ONLY
    # host PATH first, then the guest's own (it has the sbin dirs)
    export PATH="${VCAN_VM_HOST_PATH:+$VCAN_VM_HOST_PATH:}$PATH"
    cd "$VCAN_VM_REPO" || fail "no repo at $VCAN_VM_REPO in the guest"
    ip -details link show vcan0 >>"$out/setup.log" 2>&1
    env | sort >"$out/guest_env.txt"
    "${VCAN_VM_CMD[@]}" </dev/null >>"$out/stdout.log" 2>>"$out/stderr.log"
    rc=$?
    echo "$rc" >"$out/rc.tmp" && mv "$out/rc.tmp" "$out/rc"
    sync
    exit "$rc"
}

# ------------------------------------------------------------------ host side
# newest /boot/vmlinuz-*-amd64 whose modules include vcan (so: not a cloud kernel)
find_kernel() {
    local k ver best="" bestver=""
    for k in /boot/vmlinuz-*-amd64; do
        [[ -r "$k" ]] || continue
        ver=${k#/boot/vmlinuz-}
        [[ "$ver" == *cloud* ]] && continue # Debian's cloud kernel has no CAN
        compgen -G "/lib/modules/$ver/kernel/drivers/net/can/vcan.ko*" >/dev/null || continue
        [[ -f "/lib/modules/$ver/modules.dep" ]] || continue
        if [[ -z "$bestver" || "$(printf '%s\n%s\n' "$bestver" "$ver" | sort -V | tail -n 1)" == "$ver" ]]; then
            best=$k bestver=$ver
        fi
    done
    [[ -n "$best" ]] && echo "$best"
}

# the allow-list of host variables handed to the guest, as bash `export`s
guest_env() {
    local name boot_ld
    while IFS= read -r name; do
        case "$name" in
            PATH) printf 'export VCAN_VM_HOST_PATH=%q\n' "$host_path" ;;
            ROS_HOME | ROS_LOG_DIR | ROS_LOCALHOST_ONLY | PYTHONPYCACHEPREFIX) ;;
            VIRTUAL_ENV | LD_LIBRARY_PATH | PYTHONPATH | CMAKE_PREFIX_PATH | CI | LANG | LC_* | TZ | \
                PYTHON* | PYTEST_* | HYPOTHESIS_* | COVERAGE_* | ROS_* | RMW_* | RCUTILS_* | RCL_* | \
                AMENT_* | COLCON_* | FASTRTPS_* | FASTDDS_* | CYCLONEDDS_* | CTS_*)
                printf 'export %s=%q\n' "$name" "${!name}" ;;
        esac
    done < <(compgen -e)
    # The ROS wheels' .pth bootstrapper re-execs every venv python once to set
    # LD_LIBRARY_PATH; under TCG each interpreter start costs seconds, so hand
    # the guest the already-bootstrapped environment (same paths there).
    if [[ -n "${_ROS_WHEELS_BOOTSTRAP_COMPLETE:-}" ]]; then
        printf 'export _ROS_WHEELS_BOOTSTRAP_COMPLETE=%q\n' "$_ROS_WHEELS_BOOTSTRAP_COMPLETE"
    elif [[ -x "$repo/.venv/bin/python" ]] &&
        boot_ld=$("$repo/.venv/bin/python" -c 'import os
if os.environ.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE"): print(os.environ.get("LD_LIBRARY_PATH", ""))' 2>/dev/null) &&
        [[ -n "$boot_ld" ]]; then
        printf 'export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1 LD_LIBRARY_PATH=%q\n' "$boot_ld"
    fi
    printf 'VCAN_VM_REPO=%q\n' "$repo"
    printf 'VCAN_VM_CMD=('
    printf '%q ' "$@"
    printf ')\n'
}

show_console() {
    tail -n 30 "$out/console.log" | tr -d '\r\0' | sed 's/^[[:space:]]*//; s/^/vcan_vm:   /' >&2
}

host_main() {
    local host_path=$PATH timeout_s=1800 keep=0 here repo self kernel vng tool out cpus
    local t0 vm_pid tail_out tail_err vm_rc elapsed rc boot interrupted="" sig
    local -a accel vng_cmd
    while (($#)); do
        case "$1" in
            --timeout) [[ $# -ge 2 ]] || die "--timeout needs a value"; timeout_s=$2; shift 2 ;;
            --timeout=*) timeout_s=${1#*=}; shift ;;
            --keep) keep=1; shift ;;
            --) shift; break ;;
            -h | --help) sed -n '2,/^set -uo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
            -*) die "unknown option $1 (usage: tools/vcan_vm.sh [--timeout S] [--keep] -- CMD...)" ;;
            *) break ;;
        esac
    done
    (($#)) || die "no command (usage: tools/vcan_vm.sh [--timeout S] [--keep] -- CMD...)"
    [[ "$timeout_s" =~ ^[0-9]+$ && "$timeout_s" -gt 0 ]] || die "--timeout wants whole seconds, got '$timeout_s'"

    here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P) || die "cannot locate myself"
    repo=$(cd "$here/.." && pwd -P)
    self="$here/$(basename "${BASH_SOURCE[0]}")"

    if [[ -e /sys/class/net/vcan0 && "${VCAN_VM_FORCE:-0}" != 1 ]]; then
        echo "vcan_vm: this host has vcan0: running the command directly" >&2
        cd "$repo" || die "cannot cd to $repo"
        export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
        unset ROS_LOCALHOST_ONLY
        exec timeout -k 10 "$timeout_s" "$@"
    fi

    # --- prerequisites
    kernel=${VCAN_VM_KERNEL:-$(find_kernel)}
    [[ -n "$kernel" && -r "$kernel" ]] ||
        die "no bootable kernel with vcan: want /boot/vmlinuz-*-amd64 plus /lib/modules/<ver>/kernel/drivers/net/can/vcan.ko (apt-get install linux-image-amd64; not the cloud kernel)"
    vng=$(command -v vng || true)
    [[ -z "$vng" && -x "$repo/.venv/bin/vng" ]] && vng="$repo/.venv/bin/vng"
    [[ -n "$vng" ]] || die "vng not found: $repo/.venv/bin/pip install virtme-ng"
    for tool in qemu-system-x86_64:qemu-system-x86 busybox:busybox-static modprobe:kmod ip:iproute2 \
        candump:can-utils timeout:coreutils; do
        command -v "${tool%%:*}" >/dev/null || [[ -x "/sbin/${tool%%:*}" || -x "/usr/sbin/${tool%%:*}" ]] ||
            die "${tool%%:*} not found: apt-get install ${tool#*:}"
    done
    if [[ -f "$repo/setup.py" && ! -f "$repo/install/setup.bash" ]]; then
        echo "vcan_vm: note: no $repo/install (colcon build it on the host first if the tests need it: the guest cannot write the repo)" >&2
    fi
    # vng runs its helpers (virtme-run, ...) from PATH: they live beside it
    PATH="$(dirname "$vng"):$PATH"

    out=$(mktemp -d "${TMPDIR:-/tmp}/vcan_vm.XXXXXX") || die "mktemp failed"
    out=$(cd "$out" && pwd -P)
    : >"$out/stdout.log"
    : >"$out/stderr.log"
    # the guest's environment: the host's (allow-listed), with the colcon
    # install sourced here, where it is fast
    (
        PATH=$host_path
        if [[ -f "$repo/install/setup.bash" ]]; then
            set +u
            # shellcheck source=/dev/null
            source "$repo/install/setup.bash" >"$out/setup.log" 2>&1 || exit 1
            set -u
            host_path=$PATH
        fi
        guest_env "$@"
    ) >"$out/env.sh" || die "could not write $out/env.sh (sourcing $repo/install/setup.bash failed? see $out/setup.log)"

    cpus=${VCAN_VM_CPUS:-$(nproc 2>/dev/null || echo 2)}
    ((cpus > 4)) && cpus=4
    accel=(--disable-kvm)
    [[ "${VCAN_VM_KVM:-0}" == 1 ]] && accel=()
    vng_cmd=("$vng" --run "$kernel" "${accel[@]}" --force-9p
        --cpus "$cpus" --memory "${VCAN_VM_MEMORY:-2G}"
        --cwd "$repo" --rwdir "$out"
        --exec "/bin/bash $(printf %q "$self") --guest $(printf %q "$out")")
    printf '%q ' "${vng_cmd[@]}" >"$out/vng_cmd.txt"

    echo "vcan_vm: booting $(basename "$kernel") in qemu ($([[ ${#accel[@]} -eq 0 ]] && echo KVM || echo TCG), $cpus CPUs), results in $out" >&2
    t0=$(date +%s)
    # through a pipe: qemu reopens its stdout (/proc/self/fd/1) several times
    # with O_TRUNC, which leaves a plain file full of NULs
    timeout -k 15 "$timeout_s" "${vng_cmd[@]}" </dev/null > >(cat >"$out/console.log") 2>&1 &
    vm_pid=$!
    for sig in INT TERM HUP; do
        # shellcheck disable=SC2064
        trap "interrupted=$sig; kill -TERM $vm_pid 2>/dev/null" "$sig"
    done
    # stream CMD's output while it runs; with --pid, tail ends (after a last
    # read) once the VM is gone
    tail -n +1 -s 0.5 --pid="$vm_pid" -f "$out/stdout.log" &
    tail_out=$!
    tail -n +1 -s 0.5 --pid="$vm_pid" -f "$out/stderr.log" >&2 &
    tail_err=$!
    wait "$vm_pid"
    vm_rc=$?
    # `wait` returns early (>128) when a trapped signal arrives: wait for real
    while kill -0 "$vm_pid" 2>/dev/null; do
        wait "$vm_pid"
        vm_rc=$?
    done
    wait "$tail_out" "$tail_err" 2>/dev/null
    trap - INT TERM HUP
    elapsed=$(($(date +%s) - t0))

    if [[ -f "$out/rc" ]]; then
        rc=$(<"$out/rc")
        boot=""
        [[ -f "$out/t_guest_start" ]] &&
            boot=" (boot to guest shell $(awk -v a="$(<"$out/t_guest_start")" -v b="$t0" 'BEGIN{printf "%.0f", a-b}')s)"
        echo "vcan_vm: command exited $rc; whole VM run took ${elapsed}s$boot" >&2
        ((keep)) || rm -rf "$out"
        exit "$rc"
    fi
    sleep 1 # let the console.log pipe drain
    if [[ -n "$interrupted" ]]; then
        echo "vcan_vm: interrupted by SIG$interrupted; VM stopped. Results kept in $out" >&2
        rc=$((128 + $(kill -l "$interrupted")))
    elif ((vm_rc == 124)); then
        if [[ -f "$out/t_guest_start" ]]; then
            echo "vcan_vm: TIMED OUT after ${timeout_s}s (--timeout): the command was still running. Results kept in $out" >&2
        else
            echo "vcan_vm: TIMED OUT after ${timeout_s}s (--timeout) before the guest had booted. Results kept in $out; last console lines:" >&2
            show_console
        fi
        rc=124
    elif [[ -f "$out/guest_error" ]]; then
        echo "vcan_vm: guest setup failed: $(<"$out/guest_error"). Results kept in $out" >&2
        [[ -f "$out/setup.log" ]] && sed 's/^/vcan_vm:   /' "$out/setup.log" >&2
        rc=125
    else
        echo "vcan_vm: the VM failed (vng exit $vm_rc after ${elapsed}s) before the command finished. Results kept in $out; last console lines:" >&2
        show_console
        rc=125
    fi
    exit "$rc"
}

if [[ "${1:-}" == "--guest" ]]; then guest_main "$@"; else host_main "$@"; fi; exit $?
