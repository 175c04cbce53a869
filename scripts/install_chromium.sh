#!/usr/bin/env bash
# Debian's chromium (headless) for the report's browser test, tests/test_report_browser.py.
# Idempotent: does nothing when `chromium` is on PATH. Skipped, with a message, where
# apt-get cannot be used (not root, no apt) or RELNAV_NO_CHROMIUM=1; the test then skips
# saying why. Exit status 0 either way: the rest of the setup does not depend on it.
set -uo pipefail
if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if [ "${RELNAV_NO_CHROMIUM:-0}" = "1" ]; then
  echo "install_chromium: RELNAV_NO_CHROMIUM=1: chromium not installed (the browser test will skip)"
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" != "0" ]; then
  echo "install_chromium: apt-get is not usable here (needs root and apt): chromium not installed (the browser test will skip)"
  exit 0
fi
if ! apt-cache policy chromium 2>/dev/null | grep -q "Candidate: [0-9]"; then
  apt-get update -qq || true
fi
if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1; then
  echo "install_chromium: apt-get install chromium failed: the browser test will skip"
fi
exit 0
