#!/usr/bin/env bash
# One-step set-up on a fresh machine: the package with its test extra at the tested versions
# (requirements/lock-py<X.Y>.txt as pip constraints; refresh: python3 tools/lock.py refresh),
# and the OSMesa library MuJoCo's headless renderer needs on a machine without a GPU.
set -euo pipefail
cd "$(dirname "$0")"
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && apt-get install -y -qq libosmesa6 >/dev/null) \
      || echo "setup.sh: could not install libosmesa6; rendering will be unavailable" >&2
  else
    echo "setup.sh: libOSMesa not found; install libosmesa6 for headless rendering" >&2
  fi
fi
lock="requirements/lock-py$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])').txt"
if [ -f "$lock" ]; then
  python3 -m pip install -q -c "$lock" -e ".[test]"
else
  echo "setup.sh: no $lock (tested: Python 3.11, and 3.12 on the GPU machine); installing pyproject.toml's ranges" >&2
  python3 -m pip install -q -e ".[test]"
fi
