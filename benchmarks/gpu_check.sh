#!/usr/bin/env bash
# The prepared GPU check from a fresh copy of the repository: a venv with jax (CUDA) at the
# version constraints.txt pins and norml[mjx], then benchmarks/gpu_check.py (benchmarks/README.md).
#
#   benchmarks/gpu_check.sh --out /tmp/gpu_check.json     # arguments go to gpu_check.py
#   benchmarks/gpu_check.sh --skip-install --dry          # reuse the venv; the CPU check
#
# Environment: GPU_CHECK_VENV (the venv, default .venv-gpu), GPU_CHECK_SKIP_INSTALL=1 (as
# --skip-install), GPU_CHECK_JAX_EXTRA (default cuda12; cuda13 needs an NVIDIA driver >= 580),
# GPU_CHECK_WHEELS (a folder of wheels: install from it alone, without a package index),
# GPU_CHECK_TOTAL_S (default 480: the whole script's seconds; without --budget, gpu_check.py gets
# what the install left, at most its default 420), GPU_CHECK_GRACE_S (default 20: the seconds
# between the check's budget and its hard stop), PYTHON (default python3). It runs in the
# repository's root: relative paths (--out, the venv, the wheels) are relative to it.
set -euo pipefail
started=$SECONDS
cd "$(dirname "$0")/.."

venv=${GPU_CHECK_VENV:-.venv-gpu}
total=${GPU_CHECK_TOTAL_S:-480}
skip_install=${GPU_CHECK_SKIP_INSTALL:-0}
grace=${GPU_CHECK_GRACE_S:-20} # seconds between the check's budget and its hard stop (SIGTERM, then SIGKILL 5 s later)

args=()
budget=""
while (($#)); do
    case $1 in
        --skip-install) skip_install=1 ;;
        --budget)
            if (($# < 2)); then
                echo "gpu_check.sh: --budget needs SECONDS" >&2
                exit 2
            fi
            args+=("$1" "$2")
            budget=$2
            shift
            ;;
        --budget=*) args+=("$1"); budget=${1#--budget=} ;;
        *) args+=("$1") ;;
    esac
    shift
done

if [[ $skip_install != 1 ]]; then
    jax_version=$(sed -n 's/^jax==\([^[:space:]]*\).*/\1/p' constraints.txt)
    if [[ -z $jax_version ]]; then
        echo "gpu_check.sh: constraints.txt pins no jax==VERSION" >&2
        exit 2
    fi
    "${PYTHON:-python3}" -m venv "$venv"
    source_flags=()
    if [[ -n ${GPU_CHECK_WHEELS:-} ]]; then
        source_flags=(--no-index --find-links "$GPU_CHECK_WHEELS")
    fi
    echo "gpu_check.sh: installing jax[${GPU_CHECK_JAX_EXTRA:-cuda12}]==$jax_version and norml[mjx] into $venv" >&2
    "$venv/bin/python" -m pip install -q "${source_flags[@]}" -c constraints.txt \
        "jax[${GPU_CHECK_JAX_EXTRA:-cuda12}]==$jax_version" -e ".[mjx]"
    echo "gpu_check.sh: installed in $((SECONDS - started)) s" >&2
elif [[ ! -x $venv/bin/python ]]; then
    echo "gpu_check.sh: --skip-install, but $venv has no bin/python" >&2
    exit 2
fi

if [[ -z $budget ]]; then
    budget=$((total - (SECONDS - started) - grace))
    ((budget > 420)) && budget=420
    ((budget < 1)) && budget=1 # the device facts still get reported
    args+=(--budget "$budget")
fi
limit=$("$venv/bin/python" -c "import math, sys; print(math.ceil(float(sys.argv[1])) + $grace - 5)" "$budget")
echo "gpu_check.sh: gpu_check.py with a budget of $budget s, stopped after $limit s" >&2
PYTHONUNBUFFERED=1 exec timeout --signal=TERM --kill-after=5 "$limit" "$venv/bin/python" benchmarks/gpu_check.py "${args[@]}"
