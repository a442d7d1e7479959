#!/bin/sh
# Run a pre-woken demo with the scheduler's switches recorded by tracefs into a ring buffer
# (nothing reads it during the run, unlike perf's reader), then attribute its slow cycles:
#   bench/tail_trace.sh DIR [demo flags...]     (root; docs/tails.md)
# writes DIR (the demo's --out), DIR/sched.txt, and prints bench/tail_sched.py's summary.
set -eu
dir=$1; shift
kairos=${KAIROS:-target/release/kairos}
t=/sys/kernel/tracing
mounted=0
if [ ! -e $t/trace ]; then mount -t tracefs nodev $t; mounted=1; fi
old_clock=$(sed 's/.*\[\(.*\)\].*/\1/' $t/trace_clock)
old_on=$(cat $t/tracing_on)
old_size=$(sed 's/ .*//' $t/buffer_size_kb)
old_switch=$(cat $t/events/sched/sched_switch/enable)
# As it was found: clock, buffer size (this one is 128 MiB a CPU), the event, tracing_on, and
# tracefs unmounted if it was.
cleanup() {
    echo 0 > $t/tracing_on
    echo "$old_switch" > $t/events/sched/sched_switch/enable
    echo "$old_clock" > $t/trace_clock
    echo "$old_size" > $t/buffer_size_kb
    echo "$old_on" > $t/tracing_on
    if [ $mounted = 1 ]; then umount $t; fi
}
trap cleanup EXIT
echo mono > $t/trace_clock
echo 131072 > $t/buffer_size_kb
echo > $t/trace
echo 1 > $t/events/sched/sched_switch/enable
echo 1 > $t/tracing_on
"$kairos" demo --prewake --no-baseline --speed 1 --out "$dir" "$@"
echo 0 > $t/tracing_on
cat $t/trace > "$dir/sched.txt"
python3 "$(dirname "$0")/tail_sched.py" "$dir" "$dir/sched.txt"
