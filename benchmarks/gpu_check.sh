#!/usr/bin/env bash
# The GPU path in one call, on a fresh machine with an NVIDIA GPU and this repo, in under 5 minutes:
# a venv with a CUDA build of torch and this repo, the tests marked `cuda` (every script trains a tiny
# budget on the GPU with every tensor there, and resumes), then benchmarks/update_speed.py --device cuda.
#
#   bash benchmarks/gpu_check.sh              # installs from PyPI (its default Linux torch wheel is a CUDA build)
#   bash benchmarks/gpu_check.sh WHEEL_DIR    # no network: the machine's own CUDA torch (and setuptools), the
#                                             # rest from wheels made elsewhere, e.g. for Python 3.12:
#       pip download --only-binary=:all: --python-version 3.12 --platform manylinux2014_x86_64 -d WHEEL_DIR \
#           "gymnasium[mujoco]>=1.0,<2" mujoco tyro "minari[hdf5]>=0.5,<0.6"
#
# It ends with a summary, one line per stage, and exits non-zero when a stage failed.
set -u
cd "$(dirname "$0")/.."
export wheels="${1:-}" venv="${GPU_CHECK_VENV:-/tmp/alh-gpu-venv}"
log=$(mktemp -d)
declare -a summary
status=0

stage() {  # stage NAME SECONDS COMMAND...: run it with a time limit, keep its output, record the outcome
    local name=$1 limit=$2
    shift 2
    echo "=== $name"
    local start=$SECONDS
    if declare -F "$1" >/dev/null; then  # a function of this script: timeout runs programs only
        export -f "$1"
        set -- bash -c "$1"
    fi
    timeout "$limit" "$@" 2>&1 | tee "$log/$name.log"
    local rc=${PIPESTATUS[0]}
    local took=$((SECONDS - start))
    if [ "$rc" -eq 0 ]; then
        summary+=("PASS  $name (${took}s)")
    else
        summary+=("FAIL  $name (exit $rc after ${took}s; $( [ "$rc" -eq 124 ] && echo "time limit ${limit}s" || echo "see above"))")
        status=1
    fi
    return "$rc"
}

install() {
    # --system-site-packages: an image that already holds a CUDA torch keeps it (no 2 GB download)
    python3 -m venv --system-site-packages "$venv" || return 1
    # shellcheck disable=SC1091
    . "$venv/bin/activate"
    if [ -n "$wheels" ]; then
        python -m pip install -q --no-index --find-links "$wheels" --no-build-isolation -e . pytest || return 1
    else
        python -c "import torch, sys; sys.exit(not torch.cuda.is_available())" 2>/dev/null \
            || python -m pip install -q torch || return 1
        python -m pip install -q -e ".[test]" || return 1
    fi
    python - <<'EOF'
import torch
assert torch.cuda.is_available(), f"torch {torch.__version__} sees no CUDA device (a CPU build, or no driver)"
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, {torch.cuda.get_device_name(0)}")
EOF
}

command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
if stage install 150 install; then
    . "$venv/bin/activate"
    stage cuda-tests 150 python -m pytest -q -m cuda -p no:cacheprovider tests/test_cuda.py
    stage benchmark 120 python benchmarks/update_speed.py --device cuda --updates 200 --repeats 2 --warmup 600 \
        --profile-updates 0
fi

echo
echo "=== summary ($(date -u +%FT%TZ), $(hostname))"
printf '%s\n' "${summary[@]}"
if [ -f "$log/cuda-tests.log" ]; then
    echo "cuda tests: $(grep -E '[0-9]+ (passed|failed|skipped|error)' "$log/cuda-tests.log" | tail -1)"
fi
if [ -f "$log/benchmark.log" ]; then
    grep -E '^\| (hopper|case-study) ' "$log/benchmark.log"
fi
exit "$status"
