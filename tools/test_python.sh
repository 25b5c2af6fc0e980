#!/usr/bin/env bash
# Builds the Python package (crates/occ-py) as an abi3 wheel with maturin from PyPI and runs its
# pytest suite against the CLI. Used by .ci/run after the Rust tests; needs python3 (venv) and
# the debug `forecastocc` binary those tests built.
#   bash tools/test_python.sh
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/pyvenv
if [ ! -x "$venv/bin/pip" ]; then
  rm -rf "$venv"
  python3 -m venv "$venv" || { rm -rf "$venv"; echo "test_python: cannot create a venv" >&2; exit 1; }
fi
"$venv/bin/pip" install -q --upgrade pip
"$venv/bin/pip" install -q "maturin>=1.9,<2" "numpy>=1.21" pytest
# --profile dev: the dependencies are the ones `cargo test` already built (optimised, see
# Cargo.toml), so the wheel costs one compile of the bindings and a link
rm -f target/wheels/forecastocc-*.whl
"$venv/bin/maturin" build -q --profile dev -m crates/occ-py/Cargo.toml --out target/wheels
"$venv/bin/pip" install -q --force-reinstall --no-deps target/wheels/forecastocc-*.whl
# the binary `cargo test --workspace` built (built here if missing)
[ -x target/debug/forecastocc ] || cargo build -q -p occ-cli
FORECASTOCC_BIN="$(pwd)/target/debug/forecastocc" "$venv/bin/python" -m pytest -q crates/occ-py/tests
