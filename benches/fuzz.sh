#!/usr/bin/env bash
# The long run of the suite's fuzzers: arbitrary arrays through the mesh API
# (tests/core/test_mesh_validation.py) and damaged mesh files through the readers
# (tests/core/test_mesh_files.py), each with N examples instead of the suite's few dozen.
# A failure is a crash, a hang or an exception other than the documented ones; hypothesis
# prints the smallest input that shows it.
#   bash benches/fuzz.sh [N]        (default 20000)
set -euo pipefail
cd "$(dirname "$0")/.."
export SHAPECORR_FUZZ_EXAMPLES="${1:-20000}"
exec python -m pytest -q -p no:cacheprovider \
  tests/core/test_mesh_validation.py::test_arbitrary_arrays_are_either_accepted_or_rejected_with_issues \
  tests/core/test_mesh_files.py::test_a_damaged_mesh_file_is_read_or_refused_never_crashes
