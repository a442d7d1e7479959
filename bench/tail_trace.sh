#!/bin/sh
# Run a pre-woken demo with the scheduler's switches recorded by tracefs into a ring buffer
# (nothing reads it during the run, unlike perf's reader), then attribute its slow cycles:
#   bench/tail_trace.sh DIR [demo flags...]     (root; docs/tails.md)
# writes DIR (the demo's --out), DIR/sched.txt, and prints bench/tail_sched.py's summary.
set -eu
dir=$1; shift
kairos=${KAIROS:-target/release/kairos}
t=/sys/kernel/tracing
[ -e $t/trace ] || mount -t tracefs nodev $t
old_clock=$(sed 's/.*\[\(.*\)\].*/\1/' $t/trace_clock)
cleanup() {
    echo 0 > $t/tracing_on
    echo 0 > $t/events/sched/sched_switch/enable
    echo "$old_clock" > $t/trace_clock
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
