#!/usr/bin/env bash
# Build (scripts/build.sh), then `colcon test` and `colcon test-result --verbose`.
# Exits non-zero on any test failure or error, on a colcon error, and when no test ran at all.
# Ends with a line "fivebar: N passed, N failed, N skipped". Extra arguments go to `colcon test`
# (e.g. --packages-select fivebar_kinematics).
set -euo pipefail
# shellcheck source=scripts/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

"$FIVEBAR_ROOT/scripts/build.sh"
fivebar_env overlay
cd "$FIVEBAR_ROOT"
fivebar_lock

# Drop results of earlier runs so that the summary counts this run only.
fivebar_colcon test-result --delete-yes >/dev/null
t0=$SECONDS
test_rc=0
# Sequential: node tests start ROS processes and the machine has 2 cores.
fivebar_colcon test --executor sequential --event-handlers console_direct+ \
    --return-code-on-test-failure "$@" || test_rc=$?
echo "fivebar: colcon test finished in $((SECONDS - t0)) s (exit $test_rc)"

result_rc=0
summary="$(fivebar_colcon test-result --verbose 2>&1)" || result_rc=$?
echo "$summary"

line="$(grep -E '^Summary: [0-9]+ tests' <<<"$summary" | tail -n 1 || true)"
if [[ "$line" =~ ^Summary:\ ([0-9]+)\ tests?,\ ([0-9]+)\ errors?,\ ([0-9]+)\ failures?,\ ([0-9]+)\ skipped ]]; then
    tests=${BASH_REMATCH[1]} errors=${BASH_REMATCH[2]} failures=${BASH_REMATCH[3]}
    skipped=${BASH_REMATCH[4]}
else
    tests=0 errors=0 failures=0 skipped=0
fi
passed=$((tests - errors - failures - skipped))

status=0
if [ "$tests" -eq 0 ]; then
    echo "fivebar: error: no test ran" >&2
    status=1
fi
[ "$test_rc" -eq 0 ] || status=1
[ "$result_rc" -eq 0 ] || status=1
echo "fivebar: $passed passed, $((errors + failures)) failed, $skipped skipped"
exit "$status"
