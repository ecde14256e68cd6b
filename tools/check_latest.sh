#!/usr/bin/env bash
# A warning before a release breaks us (docs/dependencies.md).
#
# Usage: tools/check_latest.sh [WORKDIR]      (KEEP=1 keeps WORKDIR's venv afterwards)
#
# Creates a throw-away venv, installs the project with the NEWEST releases of every
# dependency that pyproject.toml allows (no lock, --upgrade --upgrade-strategy eager), runs
# the test suite there with the README's pytest arguments, then prints the versions that
# differ from requirements/ci.txt, the newest releases of the capped dependencies, and the
# result. Exit status: pytest's (0 = the suite passes on the newest releases).
# Takes about 8 minutes and both cores of the project's VM; run it with `nice`.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
LOCK=$ROOT/requirements/ci.txt
WORK=${1:-$(mktemp -d "${TMPDIR:-/tmp}/clmpc-latest.XXXXXX")}
mkdir -p "$WORK"
PY=$WORK/venv/bin/python
export PIP_DISABLE_PIP_VERSION_CHECK=1

echo "check_latest: $(date -u '+%Y-%m-%d %H:%M UTC'), $(python --version 2>&1), in $WORK"
rm -rf "$WORK/venv"
python -m venv "$WORK/venv" || exit 2
"$PY" -m pip install -q --upgrade pip || exit 2
# -e: the suite tests the checkout's sources (python -m pytest puts the checkout first)
if ! "$PY" -m pip install -q --upgrade --upgrade-strategy eager -e ".[test]" \
        >"$WORK/install.log" 2>&1; then
    tail -30 "$WORK/install.log"
    echo "check_latest: RESULT: the newest releases do not install (log: $WORK/install.log)"
    exit 2
fi

# The README's pytest arguments (the test command of its set-up section, as tests/test_docs.py
# reads it), so that this runs what CI runs.
ARGS=$(python - <<'EOF'
import re
from pathlib import Path
text = Path("README.md").read_text().split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
command = re.findall(r"```bash\n(.+?)\n```", text)[1]
print(command.split("python -m pytest", 1)[1].split("&&", 1)[0].strip())
EOF
) || exit 2
echo "check_latest: python -m pytest $ARGS"
START=$(date +%s)
# shellcheck disable=SC2086  # ARGS is a list of arguments
"$PY" -m pytest $ARGS -rfE --junitxml="$WORK/junit.xml" 2>&1 | tee "$WORK/pytest.log" | tail -40
RC=${PIPESTATUS[0]}
ELAPSED=$(( $(date +%s) - START ))

echo
echo "check_latest: versions that differ from requirements/ci.txt (lock -> newest):"
"$PY" -m pip freeze --all --exclude-editable >"$WORK/freeze.txt"
"$PY" - "$LOCK" "$WORK/freeze.txt" <<'EOF'
import re
import sys


def pins(path):
    out = {}
    for line in open(path):
        m = re.match(r"^([A-Za-z0-9_.-]+)==([^\s\\;]+)", line)
        if m:
            out[re.sub(r"[-_.]+", "-", m.group(1)).lower()] = m.group(2)
    return out


lock, now = pins(sys.argv[1]), pins(sys.argv[2])
same = 0
for name in sorted(set(lock) | set(now)):
    a, b = lock.get(name), now.get(name)
    if name == "pip" and a is None:
        continue
    if a == b:
        same += 1
    else:
        print(f"  {name:24} {a or '(not in the lock)':>20} -> {b or '(not installed)'}")
print(f"  ({same} packages as locked)")
EOF

echo "check_latest: newest releases of the capped dependencies (pyproject.toml's upper bounds):"
for dep in viser rerun-sdk; do
    "$PY" -m pip index versions "$dep" 2>/dev/null | head -1 | sed 's/^/  newest release: /'
    "$PY" -m pip show "$dep" 2>/dev/null | sed -n 's/^Version: /  installed (within the bound): /p'
done

echo
SUMMARY=$("$PY" - "$WORK/junit.xml" <<'EOF'
import sys
import xml.etree.ElementTree as ET

try:
    root = ET.parse(sys.argv[1]).getroot()
except (OSError, ET.ParseError):
    print("no junit report")
    raise SystemExit
suites = [root] if root.tag == "testsuite" else list(root)
get = lambda k: sum(int(s.get(k, 0)) for s in suites)  # noqa: E731
total, fail, err, skip = get("tests"), get("failures"), get("errors"), get("skipped")
print(f"{total - fail - err - skip} passed, {fail} failed, {err} errors, "
      f"{skip} skipped or xfailed")
EOF
)
if [ "$RC" -eq 0 ]; then VERDICT=PASS; else VERDICT="FAIL (pytest exit $RC)"; fi
echo "check_latest: RESULT: $VERDICT: $SUMMARY in ${ELAPSED} s ($(date -u '+%Y-%m-%d'))"
echo "check_latest: logs in $WORK (pytest.log, install.log, freeze.txt)"
if [ "${KEEP:-0}" != 1 ]; then rm -rf "$WORK/venv"; fi
exit "$RC"
