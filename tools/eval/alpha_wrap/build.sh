#!/usr/bin/env bash
# Builds the CGAL 3D Alpha Wrapping peer of the evaluation into .cache/alpha-wrap/alpha_wrap.
#
#   tools/eval/alpha_wrap/build.sh          # installs what is missing (Debian packages), then compiles
#
# Needs Debian's libcgal-dev (CGAL 5.5, header-only; pulls in Boost, GMP, MPFR) and g++. When a
# package is missing and we may install (root), `apt-get update` runs once and the packages
# are installed; otherwise the script says what to install and stops.
set -eu
cd "$(dirname "$0")/../../.."
OUT="${ALPHA_WRAP_OUT:-.cache/alpha-wrap}"
PACKAGES="libcgal-dev g++"
missing=""
for p in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
    if [ "$(id -u)" != 0 ]; then
        echo "alpha_wrap/build.sh: missing Debian packages:$missing (apt-get install$missing as root)" >&2
        exit 1
    fi
    echo "alpha_wrap/build.sh: installing$missing" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing
fi
mkdir -p "$OUT"
# -DNDEBUG: CGAL's own assertions off, as in a release build of an application using it.
nice -n "${NICE:-5}" g++ -std=c++17 -O2 -DNDEBUG -DCGAL_NDEBUG tools/eval/alpha_wrap/alpha_wrap.cpp \
    -o "$OUT/alpha_wrap.tmp" -lgmp -lmpfr -lpthread
mv "$OUT/alpha_wrap.tmp" "$OUT/alpha_wrap"
echo "alpha_wrap/build.sh: built $OUT/alpha_wrap" >&2
