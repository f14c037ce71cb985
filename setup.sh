#!/usr/bin/env bash
# ginscal set-up: Debian packages, a virtual environment in .venv, the package, the FMUs.
#
#   ./setup.sh          the tool itself (run the paper's scenario afterwards)
#   ./setup.sh --test   the same, plus what the test suite needs (test extras, the
#                       third-party FMI masters, the CPU Vulkan driver for screenshots)
#
# Idempotent: a second run only checks. Needs Python >= 3.11 and the package registries.
set -euo pipefail
cd "$(dirname "$0")"

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

# --- Debian packages -------------------------------------------------------------
# gcc: compiles the FMUs' native loader (hosts without Python);
# libtbb12: the ecos FMI master (tests); mesa-vulkan-drivers: headless Rerun screenshots (tests);
# xvfb: the test of --rerun-spawn under a virtual display
debs=(gcc libc6-dev)
[ $want_test = 1 ] && debs+=(libtbb12 mesa-vulkan-drivers xvfb)
if command -v dpkg-query >/dev/null 2>&1; then
  missing=()
  for p in "${debs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    sudo=""
    [ "$(id -u)" = 0 ] || sudo="sudo"
    echo "setup: installing Debian packages: ${missing[*]}"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
else
  echo "setup: not a Debian system; make sure these are installed: ${debs[*]}" >&2
fi

# --- Python environment ----------------------------------------------------------
py=""
for c in python3.11 python3.12 python3.13 python3; do
  if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    py="$c"; break
  fi
done
[ -n "$py" ] || { echo "setup: Python >= 3.11 not found on PATH" >&2; exit 1; }
[ -x .venv/bin/python ] || "$py" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
extras=""
[ $want_test = 1 ] && extras="[test,masters]"
# setuptools reports every editable install of a layout other than a plain src/ or flat one
# (ours maps three folders into the package: components/, fmus/, orchestrator/ -> ginscal.*)
# with an InformationOnly notice, "Editable installation. Please be careful with folders in
# your working directory with the same name as your package ...", that pip shows as a
# BuildBackendWarning. No setting selects a quiet strategy for such a layout (the "compat"
# mode warns that it is deprecated, "strict" prints another notice), so exactly that notice
# is filtered here, for this command only; any other warning still shows.
PYTHONWARNINGS="ignore:Editable installation.:UserWarning" \
  .venv/bin/python -m pip install -q -e ".${extras}"

# --- FMUs ------------------------------------------------------------------------
# builds the FMUs that are missing or stale (built from other sources), then compiles the numba
# kernels into ~/.cache/ginscal/numba (or $GINSCAL_NUMBA_CACHE), so that no run and no freshly
# unpacked FMU compiles; FMUs that are up to date are only checked (`ginscal build-fmus` alone
# rebuilds them all)
.venv/bin/ginscal build-fmus --if-stale
echo "setup: done (.venv ready, FMUs in fmus/build/)"
