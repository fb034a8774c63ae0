#!/bin/sh
# Debian's chromium for the monitor's browser tests (driven by Playwright; Playwright's own
# browser download is never used). Idempotent: does nothing when /usr/bin/chromium exists.
set -e
[ -x /usr/bin/chromium ] && exit 0
if [ "$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
  echo "ensure-chromium: /usr/bin/chromium is missing; install Debian's chromium package as root" >&2; exit 1
fi
echo "ensure-chromium: installing Debian's chromium for the browser tests" >&2
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
