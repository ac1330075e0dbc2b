#!/usr/bin/env bash
# Make sure an MQTT broker (Mosquitto) answers on 127.0.0.1:1883 for the VDA 5050 tests.
# Idempotent: does nothing when one answers; starts mosquitto when it is installed but down;
# installs it (apt-get) only when the binary is missing. Exits non-zero if none answers.
set -euo pipefail

HOST=127.0.0.1
PORT=${FLEETBID_MQTT_PORT:-1883}
CONF=/etc/mosquitto/mosquitto.conf

answers() {
  (exec 3<>"/dev/tcp/${HOST}/${PORT}") 2>/dev/null
}

if answers; then
  echo "ensure-mqtt: broker answers on ${HOST}:${PORT}"
  exit 0
fi

MOSQUITTO=$(command -v mosquitto || true)
if [ -z "${MOSQUITTO}" ] && [ -x /usr/sbin/mosquitto ]; then
  MOSQUITTO=/usr/sbin/mosquitto
fi
if [ -z "${MOSQUITTO}" ]; then
  echo "ensure-mqtt: installing mosquitto"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq mosquitto mosquitto-clients >/dev/null
  MOSQUITTO=$(command -v mosquitto || echo /usr/sbin/mosquitto)
fi

if [ -f "${CONF}" ] && grep -q "listener ${PORT}" "${CONF}" 2>/dev/null; then
  mkdir -p /run/mosquitto /var/lib/mosquitto /var/log/mosquitto
  chown mosquitto: /run/mosquitto /var/lib/mosquitto /var/log/mosquitto 2>/dev/null || true
  "${MOSQUITTO}" -d -c "${CONF}"
else
  # No usable system config: a minimal one of our own (loopback only, anonymous, no persistence).
  OWN=/tmp/fleetbid-mosquitto-${PORT}.conf
  printf 'listener %s %s\nallow_anonymous true\npersistence false\n' "${PORT}" "${HOST}" >"${OWN}"
  "${MOSQUITTO}" -d -c "${OWN}"
fi

for _ in $(seq 1 50); do
  if answers; then
    echo "ensure-mqtt: mosquitto started on ${HOST}:${PORT}"
    exit 0
  fi
  sleep 0.1
done
echo "ensure-mqtt: no MQTT broker answers on ${HOST}:${PORT}" >&2
exit 1
