#!/usr/bin/env bash
# One-step set-up and run on a fresh Debian machine (as root, or with sudo):
#   ./run.sh demo [-o DIR]   renders the demo contact sheet and prints its path
#   ./run.sh test [ARGS]     runs the test suite (pytest ARGS)
#   ./run.sh lint            ruff check and ruff format --check (the style pyproject.toml sets)
#   ./run.sh difflight ...   any difflight command
# It installs the Debian packages the GL reference (Mesa llvmpipe through EGL), the browser
# page and Mitsuba's CPU variant (libLLVM) need, creates .venv with difflight and its extras,
# then runs the command. Re-running skips what is already there.
set -euo pipefail
cd "$(dirname "$0")"

DEB_PACKAGES=(python3 python3-venv python3-pip libegl1 libegl-mesa0 libgl1-mesa-dri chromium libllvm19)

need=()
for p in "${DEB_PACKAGES[@]}"; do
  # installed, not merely known to dpkg (a removed package keeps "deinstall ok config-files")
  [ "$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null)" = "install ok installed" ] || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "run.sh: installing Debian packages: ${need[*]}" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.difflight-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -e '.[test,gl,browser,mitsuba]'
  touch "$stamp"
fi

cmd=${1:-demo}; shift || true
case "$cmd" in
  demo) exec .venv/bin/difflight demo "$@" ;;
  test) exec .venv/bin/python -m pytest "$@" ;;
  lint) .venv/bin/ruff check . && exec .venv/bin/ruff format --check . ;;
  difflight) exec .venv/bin/difflight "$@" ;;
  *) echo "run.sh: expected demo, test, lint or difflight, got '$cmd'" >&2; exit 2 ;;
esac
