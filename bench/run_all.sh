#!/usr/bin/env bash
# Runs every benchmark and writes one JSON file per benchmark to bench/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p bench/results
for b in $(.venv/bin/python -c "from tennislab.cli import COMMANDS; print(' '.join(COMMANDS.get('bench', ('', {}))[1]))"); do
  echo "== tennislab bench $b"
  .venv/bin/tennislab bench "$b" --json | tee "bench/results/$b.json"
done
