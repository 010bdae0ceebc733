#!/usr/bin/env bash
# One-time set-up on a fresh Debian machine: system library, virtual environment, the package.
# Idempotent: re-running it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"

# open3d's wheel links against libusb-1.0.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  $SUDO apt-get install -y -q libusb-1.0-0 || { $SUDO apt-get update -q && $SUDO apt-get install -y -q libusb-1.0-0; }
fi

# MRG_BROWSER=1 (CI sets it): Debian's chromium and chromedriver for the viewer's browser test
# (tests/mrg_pipeline/test_view.py, marker browser). Not fatal: without them that test is skipped.
if [ "${MRG_BROWSER:-0}" = 1 ] && ! { command -v chromium && command -v chromedriver; } >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    $SUDO apt-get install -y -q chromium chromium-driver \
      || { $SUDO apt-get update -q && $SUDO apt-get install -y -q chromium chromium-driver; } \
      || echo "setup: could not install chromium chromium-driver; the browser test will be skipped" >&2
  else
    echo "setup: no apt-get here; install chromium and chromedriver for the browser test" >&2
  fi
fi

VENV="${MRG_VENV:-.venv}"
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
# --no-cache-dir: the wheels come from local disk, so a copy in pip's cache only costs disk (an
# install that ran out of it failed CI once). torch first, pinned to the local CPU build: any other spec would pull a multi-GB CUDA build.
"$VENV/bin/python" -m pip install -q --no-cache-dir --disable-pip-version-check torch==2.13.0
"$VENV/bin/python" -m pip install -q --no-cache-dir --disable-pip-version-check -e ".[test]"
echo "set-up done: $VENV"
