#!/usr/bin/env bash
# The one test command: sets up what the tests need (a Python virtual environment with pinned
# packages in .venv) and runs every test of the repository: the Rust workspace, then the Python
# client against the real daemon binary.
set -euo pipefail
cd "$(dirname "$0")"

venv=.venv
if [ ! -x "$venv/bin/python" ] || ! cmp -s python/requirements.txt "$venv/.requirements"; then
    echo "== setting up $venv (python/requirements.txt)"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r python/requirements.txt
    cp python/requirements.txt "$venv/.requirements"
fi

echo "== building rascened and hwsim (release; the two-process tests run them)"
cargo build --release --locked -p rascened -p rascene-cli -p rascene-hwsim -p rascene-dataset --bins

echo "== Rust tests"
RASCENE_BIN_DIR="$PWD/target/release" cargo test --workspace --locked

echo "== Python tests (live against target/release/rascened)"
RASCENED_BIN="$PWD/target/release/rascened" PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}" \
    "$venv/bin/python" -m pytest python/tests -q
