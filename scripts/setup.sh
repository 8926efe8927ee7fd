#!/usr/bin/env bash
# One setup path (idempotent): Debian packages, a venv from Debian's Python 3.11, pinned Python
# dependencies, the interface packages built into the venv, the project's packages (editable).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-$PWD/.venv}
mkdir -p build
APT_PACKAGES=(python3-venv python3-dev cmake g++ make libsqlite3-mod-spatialite
  libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri chromium postgresql-15 postgresql-15-postgis-3
  proj-data)
t0=$(date +%s)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV from /usr/bin/python3"
  /usr/bin/python3 -m venv "$VENV"
fi
stamp_deps="$VENV/.cityar-deps"
want_deps=$(cat requirements.txt constraints.txt | sha256sum | cut -c1-16)
if [ "$(cat "$stamp_deps" 2>/dev/null)" != "$want_deps" ]; then
  echo "setup: installing pinned Python packages"
  "$VENV/bin/pip" install -q --disable-pip-version-check -r requirements.txt -c constraints.txt
  echo "$want_deps" > "$stamp_deps"
fi

stamp_msgs="$VENV/.cityar-msgs"
want_msgs=$(cat src/*/package.xml src/*/CMakeLists.txt src/*/msg/*.msg src/*/srv/*.srv \
  scripts/fix_wheel_include_dirs.cmake | sha256sum | cut -c1-16)
if [ "$(cat "$stamp_msgs" 2>/dev/null)" != "$want_msgs" ]; then
  for pkg in tf2_msgs cityar_msgs; do
    echo "setup: building interface package $pkg"
    rm -rf "build/$pkg"
    cmake -S "src/$pkg" -B "build/$pkg" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$VENV/bin/python3" -DBUILD_TESTING=OFF > "build/$pkg.log" 2>&1 \
      && cmake --build "build/$pkg" -j"$(nproc)" >> "build/$pkg.log" 2>&1 \
      && cmake --install "build/$pkg" >> "build/$pkg.log" 2>&1 \
      || { echo "setup: building $pkg failed; see build/$pkg.log" >&2; tail -20 "build/$pkg.log" >&2; exit 1; }
  done
  echo "$want_msgs" > "$stamp_msgs"
fi

stamp_pkgs="$VENV/.cityar-pkgs"
want_pkgs=$(cat src/cityar_*/pyproject.toml test/pyproject.toml | sha256sum | cut -c1-16)
if [ "$(cat "$stamp_pkgs" 2>/dev/null)" != "$want_pkgs" ]; then
  echo "setup: installing the project's packages (editable)"
  "$VENV/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation \
    -e src/cityar_ros -e src/cityar_import -e src/cityar_store -e src/cityar_render \
    -e src/cityar_sim -e src/cityar_tracker -e test \
    > build/pip-editable.log 2>&1 || { cat build/pip-editable.log >&2; exit 1; }
  echo "$want_pkgs" > "$stamp_pkgs"
fi
echo "setup: ready in $(( $(date +%s) - t0 )) s"
