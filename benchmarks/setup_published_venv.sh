#!/usr/bin/env bash
# Create the isolated virtual environment holding the *published* LensMC
# package (lensmc 25.10 from PyPI), used only as a reference in benchmarks.
#
# Usage:
#   bash benchmarks/setup_published_venv.sh          # create if missing/broken
#   bash benchmarks/setup_published_venv.sh --force  # delete and recreate
#
# Environment:
#   PYTHON   interpreter used to create the venv (default: python3)
#
# The venv lives in benchmarks/.venv-published/ (gitignored). The script is
# idempotent: if the venv already imports lensmc 25.10 it does nothing.
# lensmc ships only as an sdist, so pip compiles its Cython/C++ extensions
# (needs g++ and the Python headers); pyFFTW comes as a binary wheel.
set -euo pipefail

LENSMC_VERSION="25.10"
NUMPY_SPEC="numpy<2.4"

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${here}/.venv-published"
python="${PYTHON:-python3}"

force=0
for arg in "$@"; do
    case "${arg}" in
        --force) force=1 ;;
        -h|--help) sed -n '2,14p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "unknown argument: ${arg}" >&2; exit 2 ;;
    esac
done

# Return 0 if the venv exists and imports the expected lensmc build.
venv_ok() {
    [[ -x "${venv}/bin/python" ]] || return 1
    "${venv}/bin/python" - "${LENSMC_VERSION}" <<'EOF' >/dev/null 2>&1
import sys
from importlib.metadata import version
import lensmc.galaxy_model  # compiled extension
import lensmc.psf, lensmc.likelihood, lensmc.measure_shear  # noqa: F401
assert version("lensmc") == sys.argv[1]
EOF
}

if [[ "${force}" -eq 0 ]] && venv_ok; then
    echo "published lensmc venv already set up: ${venv}"
    exit 0
fi

# A C++ compiler is needed to build lensmc's extensions from its sdist.
if ! command -v g++ >/dev/null 2>&1; then
    if [[ "$(id -u)" -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
        apt-get update
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends g++ python3-dev
    else
        echo "error: g++ not found; install a C++ compiler first" >&2
        exit 1
    fi
fi

rm -rf "${venv}"
"${python}" -m venv "${venv}"
"${venv}/bin/python" -m pip install --quiet --upgrade pip
"${venv}/bin/python" -m pip install "lensmc==${LENSMC_VERSION}" "${NUMPY_SPEC}"

if ! venv_ok; then
    echo "error: lensmc ${LENSMC_VERSION} does not import in ${venv}" >&2
    exit 1
fi
# Record what was resolved, for reproducibility of benchmark numbers.
"${venv}/bin/python" -m pip freeze > "${venv}/requirements-resolved.txt"
echo "published lensmc venv ready: ${venv}"
