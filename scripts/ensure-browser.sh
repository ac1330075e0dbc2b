#!/usr/bin/env bash
# Make sure the browser the dashboard tests drive is installed: Debian's Chromium at
# /usr/bin/chromium (Playwright for Python drives it; Playwright's own browser downloads are
# never used). Idempotent: does nothing when /usr/bin/chromium exists.
set -euo pipefail

CHROMIUM=/usr/bin/chromium
if [ -x "$CHROMIUM" ]; then
  echo "ensure-browser: $("$CHROMIUM" --version 2>/dev/null || echo chromium) is installed"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends chromium
if [ ! -x "$CHROMIUM" ]; then
  echo "ensure-browser: apt-get installed chromium but $CHROMIUM is missing" >&2
  exit 1
fi
echo "ensure-browser: installed $("$CHROMIUM" --version 2>/dev/null || echo chromium)"
