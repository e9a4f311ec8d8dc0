#!/usr/bin/env bash
# Lays out the `touchgrasp` import tree (toolkit/ with kernels/, viewers/ and annotations/ inside,
# as pyproject.toml maps them) in a temporary folder and puts it on PYTHONPATH, for running the
# bench/ scripts on a machine where the package cannot be pip-installed (no index).
#   source bench/uninstalled.sh
_tg_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
_tg_tree=$(mktemp -d)
cp -r "$_tg_root/toolkit" "$_tg_tree/touchgrasp"
for _d in kernels viewers annotations; do cp -r "$_tg_root/$_d" "$_tg_tree/touchgrasp/$_d"; done
export PYTHONPATH="$_tg_tree${PYTHONPATH:+:$PYTHONPATH}"
