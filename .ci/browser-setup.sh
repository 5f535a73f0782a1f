#!/usr/bin/env bash
# Debian's chromium for the headless browser check (CI runs as root on a Debian machine).
set -euo pipefail
command -v chromium >/dev/null && exit 0
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium >/dev/null
chromium --version
