#!/usr/bin/env bash
# Build the two FMI cross-check hosts that are not Python processes, from pinned sources:
#
#   fmusim    Modelica Reference-FMUs' simulator, FMI 1.0, 2.0 and 3.0 in one binary
#   fmuCheck  the FMU Compliance Checker (fmuCheck.linux64), FMI 1.0 and 2.0
#
# Usage: build_hosts.sh [--src SRC] OUT
#
# OUT receives bin/fmusim, bin/fmuCheck.linux64 and VERSIONS.txt (the commit of every source).
# Intermediate trees go to OUT/work (removed at the end unless KEEP_WORK=1).
#
# Sources, each a git repository checked out at the commit below by `git archive` (so
# nothing is downloaded at build time: CMake's ExternalProject steps are pointed at the
# exported trees). SRC holds one git repository per source, found as SRC/<owner>+<name>/repo,
# SRC/<owner>+<name> or SRC/<name> (bare or not); a source missing from SRC is cloned from
# https://github.com/<owner>/<name> when the network allows it.
#
#   modelica/Reference-FMUs           v0.0.39  c8d4e6d90fa14be49d7622badf30e38eebea5e0a
#       fmusim's sources (fmusim/, src/FMI*.c, include/). v0.0.39 is the last release that
#       ships fmusim: v0.0.40 removed it from the repository.
#   LLNL/sundials                     v7.3.0   cb681a4e3a46bcad903fb966284d6f53e85bdb94
#       CVODE, which fmusim links for model-exchange FMUs (the version v0.0.39's
#       build/build_cvode.py downloads; Debian's libsundials-dev is 6.x, whose API differs).
#   madler/zlib                       v1.3.1   51b7f2abdade71cd9bb0e7a373ef2610ec6f9daf
#       contrib/minizip, compiled into fmusim (the version its CMakeLists names).
#   modelica-tools/FMUComplianceChecker
#                        master after 2.0.4  c704b983b979f57681a5322889360b7688248088
#       The checker's sources are those of release 2.0.4 (the commits after it change licence
#       headers and the CMakeLists, which takes FMI Library from git instead of a dead SVN
#       server); development of the checker has stopped since.
#   modelon-community/fmi-library     2.0.3    4076be18d2e5506cf2d5ef4af526d93148947925
#       FMI Library, the version the checker's CMakeLists pins; expat, minizip and zlib
#       come with it (ThirdParty/).
#
# From the system (Debian packages): cmake 3.17 to 3.x (not 4: FMI Library 2.0.3 reads
# targets' LOCATION), gcc, make, git, libxml2-dev (fmusim validates model descriptions
# against the FMI schemas with it; Debian 12 has 2.9.14 where v0.0.39 links 2.14.1 statically)
# and zlib1g-dev.
#
# What differs from the upstream builds: fmusim is compiled by one gcc command from the
# source list of its CMakeLists (which wants static libxml2, zlib and CVODE under build/);
# the checker's CMakeLists is patched to skip its download step and FMI Library's tests,
# and its version header names the pinned versions instead of asking SVN.
#
# Time on 2 shared cores: 1.5 to 2.5 minutes (sundials' CVODE and FMI Library dominate).
set -euo pipefail

usage() { echo "usage: $0 [--src SRC] OUT" >&2; exit 2; }
SRC=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --src) SRC="${2:?--src needs a folder}"; shift 2 ;;
        -h|--help) sed -n '2,45p' "$0" | sed -e 's/^# //' -e 's/^#$//'; exit 0 ;;
        -*) usage ;;
        *) break ;;
    esac
done
[[ $# -eq 1 ]] || usage
OUT="$(mkdir -p "$1" && cd "$1" && pwd)"
WORK="$OUT/work"
JOBS="${JOBS:-2}"
# CMake 3.x: FMI Library 2.0.3 reads targets' LOCATION (policy CMP0026), which CMake 4
# no longer allows (a virtualenv's pip-installed cmake is often 4.x: the system's is used).
CMAKE=""
for candidate in "${CMAKE_COMMAND:-}" "$(command -v cmake || true)" /usr/bin/cmake /usr/local/bin/cmake; do
    if [[ -n "$candidate" && -x "$candidate" ]] \
            && [[ "$("$candidate" --version | head -n 1)" =~ version\ 3\.(1[7-9]|[2-9][0-9]) ]]; then
        CMAKE="$candidate"; break
    fi
done
[[ -n "$CMAKE" ]] || { echo "error: needs CMake 3.17 to 3.x (set CMAKE_COMMAND); found" \
    "$(cmake --version 2>/dev/null | head -n 1 || echo none)" >&2; exit 1; }
# ExternalProject runs the cmake that configured it, so the choice holds all through.
cmake() { "$CMAKE" "$@"; }
rm -rf "$WORK"
mkdir -p "$WORK" "$OUT/bin"
: > "$OUT/VERSIONS.txt"

# Run a build step with its output in WORK/<log>.log, shown (its end) only if it fails.
logged() {
    local log="$WORK/$1.log"
    shift
    "$@" >"$log" 2>&1 || { tail -n 60 "$log" >&2; echo "error: step failed, see $log" >&2; exit 1; }
}

# The git directory of owner/name: from SRC if it is there, else a clone into WORK.
git_dir() {
    local owner="$1" name="$2" candidate
    for candidate in "$SRC/$owner+$name/repo" "$SRC/$owner+$name" "$SRC/$name"; do
        if [[ -n "$SRC" ]] && git --git-dir="$candidate" rev-parse --git-dir >/dev/null 2>&1; then
            echo "$candidate"; return
        fi
        if [[ -n "$SRC" ]] && git -C "$candidate" rev-parse --git-dir >/dev/null 2>&1; then
            (cd "$candidate" && cd "$(git rev-parse --git-dir)" && pwd); return
        fi
    done
    echo "cloning https://github.com/$owner/$name (not in --src)" >&2
    git clone --quiet --bare "https://github.com/$owner/$name" "$WORK/clones/$owner+$name" >&2
    echo "$WORK/clones/$owner+$name"
}

# Export owner/name at commit into dest (only the given paths, if any), after checking that
# the tag names that commit.
export_source() {
    local owner="$1" name="$2" tag="$3" commit="$4" dest="$5" gd resolved
    shift 5
    gd="$(git_dir "$owner" "$name")"
    resolved="$(git --git-dir="$gd" rev-parse --verify --quiet "$commit^{commit}")" || {
        echo "error: $owner/$name has no commit $commit ($tag)" >&2; exit 1; }
    local tagged  # a label that is no tag (master-after-2.0.4) is not checked
    tagged="$(git --git-dir="$gd" rev-parse --verify --quiet "$tag^{commit}" || true)"
    [[ -z "$tagged" || "$tagged" == "$resolved" ]] || {
        echo "error: $owner/$name tag $tag is $tagged, not the pinned $commit" >&2; exit 1; }
    mkdir -p "$dest"
    # git reads the whole tree and names blobs a partial mirror lacks even when the
    # paths asked for are complete: its messages go to a log, its status still counts.
    git --git-dir="$gd" archive "$resolved" -- "$@" 2>"$WORK/archive-$name.log" | tar -x -C "$dest" \
        || { cat "$WORK/archive-$name.log" >&2; exit 1; }
    echo "$owner/$name $tag $resolved" >> "$OUT/VERSIONS.txt"
}

# ---------------------------------------------------------------- fmusim
# fmusim-gui and the models are not needed (and the mirrors may lack their large files).
export_source modelica Reference-FMUs v0.0.39 c8d4e6d90fa14be49d7622badf30e38eebea5e0a "$WORK/Reference-FMUs" \
    fmusim src include LICENSE.txt
export_source LLNL sundials v7.3.0 cb681a4e3a46bcad903fb966284d6f53e85bdb94 "$WORK/sundials" . ":(exclude)doc"
export_source madler zlib v1.3.1 51b7f2abdade71cd9bb0e7a373ef2610ec6f9daf "$WORK/zlib"

# CVODE alone, static, as Reference-FMUs' build/build_cvode.py configures it.
logged sundials-configure cmake -S "$WORK/sundials" -B "$WORK/sundials-build" -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_INSTALL_PREFIX="$WORK/cvode" -DCMAKE_INSTALL_LIBDIR=lib \
    -DBUILD_SHARED_LIBS=OFF -DBUILD_STATIC_LIBS=ON -DBUILD_TESTING=OFF \
    -DBUILD_ARKODE=OFF -DBUILD_CVODES=OFF -DBUILD_IDA=OFF -DBUILD_IDAS=OFF -DBUILD_KINSOL=OFF \
    -DBUILD_CVODE=ON -DEXAMPLES_ENABLE_C=OFF -DEXAMPLES_INSTALL=OFF \
    -DSUNDIALS_ENABLE_ERROR_CHECKS=OFF
logged sundials-build cmake --build "$WORK/sundials-build" --target install -j "$JOBS"

# fmusim's CMakeLists expects static libxml2/zlib/CVODE under build/; compiling its source
# list directly lets the system's libxml2 and zlib serve.
R="$WORK/Reference-FMUs"
FMUSIM_SOURCES=(
    src/FMI.c src/FMI1.c src/FMI2.c src/FMI3.c
    src/structured_variable_name.yy.c src/structured_variable_name.tab.c
)
for f in csv FMIUtil FMIEuler FMICVode FMIModelDescription FMIRecorder FMIZip FMISimulation \
         FMIStaticInput FMI1CSSimulation FMI1MESimulation FMI2CSSimulation FMI2MESimulation \
         FMI3CSSimulation FMI3MESimulation fmusim miniunzip; do
    FMUSIM_SOURCES+=("fmusim/$f.c")
done
mkdir -p "$WORK/fmusim-obj"
(
    cd "$R"
    # shellcheck disable=SC2046
    gcc -O2 -std=gnu11 -w -DFMUSIM_VERSION='"0.0.39"' \
        -I fmusim -I include -I "$WORK/zlib/contrib/minizip" -I "$WORK/cvode/include" \
        $(xml2-config --cflags) \
        "${FMUSIM_SOURCES[@]}" "$WORK/zlib/contrib/minizip/ioapi.c" "$WORK/zlib/contrib/minizip/unzip.c" \
        "$WORK/cvode/lib/libsundials_cvode.a" "$WORK/cvode/lib/libsundials_core.a" \
        $(xml2-config --libs) -lz -ldl -lm -o "$OUT/bin/fmusim"
)
"$OUT/bin/fmusim" --version

# ---------------------------------------------------------------- fmuCheck
C="$WORK/FMUComplianceChecker"
export_source modelica-tools FMUComplianceChecker master-after-2.0.4 c704b983b979f57681a5322889360b7688248088 "$C"
export_source modelon-community fmi-library 2.0.3 4076be18d2e5506cf2d5ef4af526d93148947925 "$C/FMIL"

# The checker's ExternalProject clones FMI Library into FMIL/: it is there already, so the
# download step goes; FMI Library's own tests (extra FMUs, a minute of build) are not needed.
sed -i -e '/GIT_REPOSITORY "https:\/\/github.com\/modelon-community\/fmi-library.git"/c\	DOWNLOAD_COMMAND ""' \
       -e '/^\tGIT_TAG 2.0.3$/d' \
       -e 's/-DFMILIB_BUILD_TESTS:BOOLEAN=ON/-DFMILIB_BUILD_TESTS:BOOLEAN=OFF/' "$C/CMakeLists.txt"
grep -q 'DOWNLOAD_COMMAND ""' "$C/CMakeLists.txt" \
    || { echo "error: could not patch the checker's CMakeLists" >&2; exit 1; }
# gcc >= 10 defaults to -fno-common; the 2017 sources define some globals in headers.
logged checker-configure cmake -S "$C" -B "$WORK/checker-build" -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_C_FLAGS="-fcommon -w" -DFMUCHK_INSTALL_PREFIX="$OUT/bin"
# The CMakeLists asks SVN for the versions it prints with -v; name the pinned ones instead.
printf '#define FMUCHK_VERSION "2.0.4+c704b98"\n#define FMIL_VERSION "2.0.3"\n' \
    > "$WORK/checker-build/fmu_checker_version.h"
logged checker-build cmake --build "$WORK/checker-build" --target install -j "$JOBS"
"$OUT/bin/fmuCheck.linux64" -v

[[ "${KEEP_WORK:-0}" == 1 ]] || rm -rf "$WORK"
echo "built in ${SECONDS} s: $OUT/bin/fmusim $OUT/bin/fmuCheck.linux64"
cat "$OUT/VERSIONS.txt"
