#!/usr/bin/env bash
# Install everything the tests need (Debian packages for the window tests when run as root,
# the package with its test extras) and run the whole suite. `.ci/run` calls this.
set -euo pipefail
cd "$(dirname "$0")/.."

SYSTEM_PACKAGES=(xvfb xauth libgl1 libegl1 libglib2.0-0 libfontconfig1 libdbus-1-3 libxkbcommon-x11-0
                 libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxcb-shape0 libxcb-randr0 libxcb-render-util0
                 libxcb-image0 libxcb-xinerama0 libxcb-xkb1 libxrender1 libxi6 libsm6 libice6 libgomp1
                 libgl1-mesa-dri libegl-mesa0)
if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  missing=()
  for package in "${SYSTEM_PACKAGES[@]}"; do
    dpkg -s "$package" >/dev/null 2>&1 || missing+=("$package")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
fi

# The evaluate extra (dlib and its models, a 100 MB download once) so the network observer is tested
# too, and the photo extra (LiteRT, 62 MB) for embody photo.
python3 -m pip install --quiet --disable-pip-version-check -e ".[test,evaluate,photo]"
# The Khronos glTF-Validator the GLB tests run (tests/test_gltf.py through tools/validate_gltf.js),
# from npm into a git-ignored folder; a 0.4 MB package, installed once (a second run only checks it).
GLTF_VALIDATOR_VERSION=2.0.0-dev.3.10
if ! grep -qs "\"version\": \"$GLTF_VALIDATOR_VERSION\"" .ci/node/node_modules/gltf-validator/package.json; then
  if ! command -v npm >/dev/null && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    echo "installing Debian packages: nodejs npm"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
  fi
  if command -v npm >/dev/null; then
    npm install --prefix .ci/node --no-save --no-audit --no-fund --loglevel=error \
      "gltf-validator@$GLTF_VALIDATOR_VERSION"
  fi
fi
# The window tests' X display outlives pytest: VTK's native windows hold an X connection to the
# end, and a display stopped under them (pytest-xvfb stops its Xvfb inside pytest) ends the run
# with Xlib's exit status 1 after every test passed.
if [ -z "${DISPLAY:-}" ] && command -v xvfb-run >/dev/null; then
  exec xvfb-run -a -s "-screen 0 1920x1080x24" python3 -m pytest -p no:xvfb "$@"
fi
exec python3 -m pytest "$@"
