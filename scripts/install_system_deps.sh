#!/usr/bin/env bash
# Install the Debian packages the build needs, when any is missing. Idempotent; needs root
# (or sudo) only when something has to be installed.
set -euo pipefail

packages=(g++ cmake make pkg-config libeigen3-dev libfftw3-dev libnlopt-cxx-dev libnlopt-dev
          libgtest-dev python3-venv
          psfex source-extractor)  # the last two make real PSFEx files in the tests
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# python3-venv is only needed when the interpreter cannot make a venv by itself.
if python3 -c 'import venv, ensurepip' 2>/dev/null; then
  missing=("${missing[@]/python3-venv}")
fi
missing=($(printf '%s\n' "${missing[@]}" | sed '/^$/d'))
[ ${#missing[@]} -eq 0 ] && exit 0

echo "installing Debian packages: ${missing[*]}"
sudo_cmd=()
[ "$(id -u)" -ne 0 ] && sudo_cmd=(sudo)
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
