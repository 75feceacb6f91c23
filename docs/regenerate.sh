#!/usr/bin/env sh
# Regenerates docs/paper-reproduction.md and docs/figures/ (Figures 2-4 of the Section 7 run,
# certify output for config/paper.toml and config/x4flyer.toml, camera latency/rate sweep).
# Run from the repository root.
set -eu
cd "$(dirname "$0")/.."
cargo run --release -p kestrel --bin kestrel -- report --out docs --paper config/paper.toml --x4flyer config/x4flyer.toml
