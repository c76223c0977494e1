#!/usr/bin/env bash
# Makes sure the programs the tests drive are on this machine: Debian's chromium for the
# browser tests, PostgreSQL's server binaries for the database tests, R (Rscript) for
# the test that reads the exports in R and a C compiler for the compiled-NLP tests. As
# root it installs what is missing with apt-get; otherwise it says what to install. In CI (CI=true) anything
# still missing afterwards is an error, since no test may be skipped there.
set -euo pipefail

missing=()
[ -x /usr/bin/chromium ] || missing+=(chromium)
if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 && ! command -v initdb >/dev/null 2>&1; then
  missing+=(postgresql)
fi
command -v Rscript >/dev/null 2>&1 || missing+=(r-base-core)
# A C compiler for the tests of REMP's compiled NLP functions (planner.compiled).
command -v cc >/dev/null 2>&1 || missing+=(gcc libc6-dev)
# runuser runs PostgreSQL as an unprivileged user when the tests run as root.
command -v runuser >/dev/null 2>&1 || missing+=(util-linux)
# Node.js and npm: ESLint for the pages' scripts and the unit tests of their logic modules.
command -v node >/dev/null 2>&1 || missing+=(nodejs)
command -v npm >/dev/null 2>&1 || missing+=(npm)

if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing test dependencies: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" fonts-dejavu-core >/dev/null
else
  echo "the browser, database, R, compiled-NLP and page-script tests need: ${missing[*]} (Debian: sudo apt-get install ${missing[*]})" >&2
  if [ "${CI:-}" = "true" ]; then
    exit 1
  fi
fi
