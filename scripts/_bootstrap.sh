# Sourced by scripts/start and scripts/test: makes .venv and installs the project when needed.
# Needs a Debian-like machine with Python >= 3.11. Installs the one system library open3d needs
# (libusb-1.0-0) when run as root; otherwise stops and says what to install.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

say() { printf 'telehaptics setup: %s\n' "$*" >&2; }
die() { say "$*"; exit 1; }

PY="${PYTHON:-python3}"
command -v "$PY" >/dev/null || die "no $PY on PATH; install Python 3.11 or newer (apt-get install python3)"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || die "$("$PY" --version 2>&1) is too old; telehaptics needs Python >= 3.11"

apt_install() {
  # Installs Debian packages when we are root with apt-get, else names them and stops.
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing $* (apt-get)"
    apt-get update -qq >/dev/null || say "apt-get update failed; trying the install anyway"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null \
      || die "apt-get install $* failed"
  else
    die "missing system packages: $*. Install them, e.g.: sudo apt-get install $*"
  fi
}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  apt_install libusb-1.0-0
fi

if [ ! -x .venv/bin/python ]; then
  say "creating .venv"
  if ! "$PY" -m venv .venv 2>/dev/null; then
    rm -rf .venv
    minor="$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    apt_install "python${minor}-venv"
    "$PY" -m venv .venv
  fi
  .venv/bin/python -m pip install -q --upgrade pip
fi

# Reinstall only when the project's dependencies changed since the last install.
stamp=".venv/.telehaptics-install"
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "installing telehaptics and its dependencies into .venv (first time: a few minutes)"
  .venv/bin/python -m pip install -q --disable-pip-version-check -e '.[dev]'
  echo "$want" > "$stamp"
fi
