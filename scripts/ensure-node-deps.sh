#!/usr/bin/env bash
# Install the Node.js packages of the VDA 5050 conformance vehicle (tests/vda5050/conformance:
# vda-5050-lib and its MQTT client, versions pinned by package-lock.json) with `npm ci`.
# Idempotent and quick when installed: does nothing while node_modules matches the lock file
# (a stamp holding the lock file's checksum). Needs node and npm (Node.js 18 or newer).
set -euo pipefail

DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/tests/vda5050/conformance"
STAMP="${DIR}/node_modules/.fleetbid-lock-sha256"

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  # Debian's Node.js (18 on bookworm) with npm; root or sudo installs it
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  echo "ensure-node-deps: installing Debian's nodejs and npm"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends nodejs npm
fi
for tool in node npm; do
  if ! command -v "${tool}" >/dev/null 2>&1; then
    echo "ensure-node-deps: ${tool} is not installed (Node.js 18+ with npm is needed)" >&2
    exit 1
  fi
done

WANT="$(sha256sum "${DIR}/package-lock.json" | cut -d' ' -f1)"
if [ -f "${STAMP}" ] && [ "$(cat "${STAMP}")" = "${WANT}" ] \
  && [ -d "${DIR}/node_modules/vda-5050-lib" ]; then
  echo "ensure-node-deps: tests/vda5050/conformance/node_modules is up to date"
  exit 0
fi

echo "ensure-node-deps: npm ci in tests/vda5050/conformance"
(cd "${DIR}" && npm ci --no-audit --no-fund --loglevel=error)
echo "${WANT}" >"${STAMP}"
node -e "require('${DIR}/node_modules/vda-5050-lib')" \
  && echo "ensure-node-deps: vda-5050-lib $(node -p "require('${DIR}/node_modules/vda-5050-lib/package.json').version") installed"
