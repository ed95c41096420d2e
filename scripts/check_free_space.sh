#!/usr/bin/env bash
# Fails early, with the numbers, when the disk cannot hold the virtual environment: pip's own
# "[Errno 28] No space left on device" comes minutes into the install and names no size.
# The venv (CUDA build of torch 2.14.1 + open_clip + llama-cpp) takes about 7 GB.
set -euo pipefail
venv=${1:-.venv}
need_gb=${2:-8}
[ -x "$venv/bin/python" ] && exit 0  # already created: pip only tops it up
free_kb=$(df -Pk . | awk 'NR == 2 {print $4}')
free_gb=$((free_kb / 1024 / 1024))
if [ "$free_gb" -lt "$need_gb" ]; then
  echo "not enough disk space for $venv: $free_gb GB free in $(pwd), about $need_gb GB needed" >&2
  echo "(the CUDA build of torch alone is 5.6 GB): free some space or clone onto a larger disk" >&2
  exit 1
fi
