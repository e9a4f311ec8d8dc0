#!/usr/bin/env bash
# System libraries the Python wheels need on Debian: open3d links libusb-1.0 and libgomp.
set -euo pipefail
missing=()
for lib in libusb-1.0.so.0 libgomp.so.1; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || missing+=("$lib")
done
[ "${#missing[@]}" -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "installing system libraries for open3d: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
else
  echo "error: open3d needs ${missing[*]}; install them first, e.g. 'sudo apt-get install libusb-1.0-0 libgomp1'" >&2
  exit 1
fi
