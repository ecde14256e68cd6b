#!/usr/bin/env bash
# Mutation testing of the numerical core, clmpc_app/core/ (docs/mutation.md). Not part of CI.
#
#   tools/mutation.sh                 every configured module, then the per-module table
#   tools/mutation.sh supervisor mpc  only these modules (their mutants are re-run)
#   tools/mutation.sh --summary       only the table of the last results
#   tools/mutation.sh --sample N mpc controller:80
#                                     a fixed random sample (seed 20) of N mutants of each
#                                     module (MODULE:N for another size), in one mutmut run
#
# Configuration: [tool.mutmut] in pyproject.toml (which files are mutated, which tests run);
# results live in build/mutmut/ (delete it for a fresh start). MUTMUT_CHILDREN sets the
# number of parallel workers (default 2); BLAS is kept to one thread per worker.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
children=${MUTMUT_CHILDREN:-2}

summary() {
    python - <<'PY'
import glob
import json
from collections import Counter

from mutmut.stats import status_by_exit_code

# score = (killed + timeout) / every mutant checked; "no tests" (no selected test runs the
# mutated function) counts against the score, "not checked" (not run yet) is left out.
cols = ["killed", "timeout", "survived", "no tests", "suspicious", "not checked"]
rows, tot = [], Counter()
for meta in sorted(glob.glob("build/mutmut/clmpc_app/core/*.py.meta")):
    with open(meta) as f:
        codes = json.load(f)["exit_code_by_key"].values()
    c = Counter(status_by_exit_code[code] for code in codes)
    c["total"] = len(codes)
    tot.update(c)
    rows.append((meta.split("/")[-1][: -len(".py.meta")], c))
rows.append(("TOTAL", tot))
print(f"{'module':16} {'mutants':>8}" + "".join(f" {k:>11}" for k in cols) + f" {'score':>7}")
for name, c in rows:
    checked = c["total"] - c["not checked"]
    score = f"{100 * (c['killed'] + c['timeout']) / checked:.1f}%" if checked else "-"
    print(f"{name:16} {c['total']:8}" + "".join(f" {c[k]:11}" for k in cols) + f" {score:>7}")
PY
}

if [[ "${1:-}" == "--summary" ]]; then
    summary
    exit 0
fi
if [[ "${1:-}" == "--sample" ]]; then
    # one mutmut run over the samples of all named modules; MODULE:N overrides N
    mapfile -t names < <(python - "${@:2}" <<'PY'
import json
import random
import sys

n = int(sys.argv[1])
for arg in sys.argv[2:]:
    module, _, k = arg.partition(":")
    with open(f"build/mutmut/clmpc_app/core/{module}.py.meta") as f:
        keys = sorted(json.load(f)["exit_code_by_key"])
    for key in sorted(random.Random(20).sample(keys, min(int(k or n), len(keys)))):
        print(key)
PY
)
    nice -n 10 mutmut run --max-children "$children" "${names[@]}"
    summary
    exit 0
fi
if [[ $# -eq 0 ]]; then
    nice -n 10 mutmut run --max-children "$children"
else
    for module in "$@"; do
        nice -n 10 mutmut run --max-children "$children" "clmpc_app.core.$module.*"
    done
fi
summary
