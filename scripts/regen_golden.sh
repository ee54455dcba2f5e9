#!/usr/bin/env bash
# Rewrites the golden recordings from the scenarios. Run this after a change that is meant to
# move the loop's outputs (the replay tests fail until you do), and say why in the commit.
set -euo pipefail
cd "$(dirname "$0")/.."
for script in scenarios/*.toml; do
  name="$(basename "$script" .toml)"
  .venv/bin/telehaptics run "$script" --record "tests/golden/$name.mcap"
done
